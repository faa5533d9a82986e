"""The one validated configuration of a run (POGEMA-style: validate once at the boundary)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, get_args

from karma_dmapf.engine.karma import PAYMENTS, PaymentName
from karma_dmapf.engine.lanes import LaneRule
from karma_dmapf.engine.maps import BUILTIN, Map, resolve, square
from karma_dmapf.engine.policies import POLICIES, PolicyName
from karma_dmapf.engine.steps import STEP_ORDERS, StepOrderName
from karma_dmapf.engine.streams import StreamMode
from karma_dmapf.engine.types import ACTION_MODELS

Loop = Literal["benchmark", "delay"]
TaskModel = Literal["delivery", "lifelong"]
PlannerMode = Literal["auto", "exact", "fast"]
ActionModel = Literal["rotate", "4-connected"]

#: One line of help per field; the CLI and the TOML reader use the same text.
FIELD_HELP = {
    "policy": "negotiation policy: " + ", ".join(POLICIES),
    "grid": "base grid side B (the simulated grid is B + 2, border included); ignored with a map",
    "map": "the floor: '' for the paper's square, a built-in map (" + ", ".join(BUILTIN) + ") or a map file",
    "agents": "number of robots",
    "ticks": "number of simulated steps T",
    "seed": "run seed",
    "tau": "Karma influence τ",
    "initial_karma": "initial Karma balance",
    "payment": "Karma payment rule: " + ", ".join(PAYMENTS) + " (peer: Eq. 6; society: all others pay the yielder)",
    "min_balance": "lowest Karma balance a payment may leave",
    "max_balance": "highest Karma balance a payment may reach (none: unbounded)",
    "delta_threshold": "Karma decision threshold δ",
    "loop": "benchmark (n initial tasks) or delay (no initial tasks)",
    "step_order": "; ".join(f"{o.name} ({o.summary})" for o in STEP_ORDERS.values()),
    "streams": "keyed (named streams, as real processes use) or reference (one generator, bit-exact)",
    "planner": "A* tie-breaking: auto (exact with reference streams, fast otherwise), exact or fast",
    "planning_horizon": "A* planning horizon (actions)",
    "horizon_buffer": "extra reservation depth beyond the horizon",
    "max_iterations": "A* pop limit per search",
    "alpha": "weight of a task's waiting time in the assignment cost",
    "stuck_after": "K: a robot with a goal that has come no closer to it for K ticks is reported stuck",
    "tasks": "delivery (pickup and delivery tasks, Hungarian assignment: the paper's) or lifelong (lifelong MAPF: "
             "every robot always has a goal, a new random station as soon as it reaches one; no assignment)",
    "delay_credit": "κ: Karma a robot earns per tick of delay, credited when its task is delivered (0: the "
                    "paper's Karma, which only payments move)",
    "actions": "rotate (turn left, turn right, forward, wait: the paper's robots) or 4-connected (one cell up, "
               "down, left or right, or wait, no rotation: MovingAI's and POGEMA's)",
    "make_way": "true: idle robots make way for everyone (token passing too) and look for a parking cell "
                "beyond ±2 when none is free nearer (a fix of starvation at high density; not the paper's)",
    "lanes": "two-way (every move between free neighbours: the paper's) or one-way (every corridor one cell wide "
             "is driven in one direction, neighbouring corridors alternating; not the paper's)",
    "right_of_way": "R: a robot with a goal that stands still and has come no closer to it for R ticks claims the "
                    "next free cells of its way, which nobody else may then plan into until it drives (0: never; "
                    "a fix of starvation where a stream of robots never leaves a gap; not the paper's)",
    "shelf_cap": "N: an idle robot outside the shelf area gets a task only while fewer than N robots are in it "
                 "or bound for it (0: no cap; the robots above it wait outside; not the paper's)",
    "strict_swaps": "true: an alternative bid against a planner's path never swaps with it, also where that path "
                    "shares a cell with a third robot (the paper's swap test misses those, and a bidder can then "
                    "offer the same conflicting route until the negotiation's round cap; not the paper's)",
}

#: Settings added after the paper's; each appears in :meth:`SimConfig.to_dict` only when it is
#: not its default, so that the paper's configurations, their digests and caches stay as they were.
_LATER = {"map": "", "stuck_after": 100, "make_way": False, "tasks": "delivery", "actions": "rotate",
          "delay_credit": 0.0, "strict_swaps": False, "lanes": "two-way", "right_of_way": 0,
          "shelf_cap": 0}


@dataclass(frozen=True)
class Layout:
    """A hand-made start: agent poses (x, y, heading) and initial tasks ((x, y), (x, y)).

    With a layout, agents are not spawned at random, the initial tasks are exactly these, and
    new tasks are spawned only if ``spawn_tasks`` is true.
    """

    agents: tuple[tuple[int, int, int], ...]
    tasks: tuple[tuple[tuple[int, int], tuple[int, int]], ...] = ()
    spawn_tasks: bool = False

    def validate(self, config: SimConfig) -> None:
        """Raise ValueError if the layout does not fit the configuration."""
        floor = config.world_map
        w, h = floor.width, floor.height
        if len(self.agents) != config.agents:
            raise ValueError(f"layout has {len(self.agents)} agents, the configuration {config.agents}")
        seen = set()
        for x, y, hd in self.agents:
            if not (0 <= x < w and 0 <= y < h) or hd not in (0, 1, 2, 3):
                raise ValueError(f"agent pose {(x, y, hd)} is off the {w}x{h} grid or has no valid heading")
            if floor.cell(x, y) in floor.blocked:
                raise ValueError(f"agent pose {(x, y, hd)} is on an obstacle")
            if (x, y) in seen:
                raise ValueError(f"two agents start on {(x, y)}")
            seen.add((x, y))
        stations = set(floor.pickups) | set(floor.deliveries)
        for a, b in self.tasks:
            for x, y in (a, b):
                if not (0 <= x < w and 0 <= y < h) or floor.cell(x, y) not in stations:
                    raise ValueError(f"task cell {(x, y)} is not a station (on the square: on the border or off "
                                     "the grid)")
            if a == b:
                raise ValueError(f"task pickup and delivery are the same cell {a}")


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines one run; equal configs give equal runs."""

    policy: PolicyName = "karma"
    grid: int = 10
    map: str = ""
    agents: int = 30
    ticks: int = 100
    seed: int = 41
    tau: float = 0.15
    initial_karma: float = 20
    payment: PaymentName = "peer"
    min_balance: float = 0
    max_balance: float | None = None
    delta_threshold: float = 0.0
    loop: Loop = "benchmark"
    step_order: StepOrderName = "v2"
    streams: StreamMode = "keyed"
    planner: PlannerMode = "auto"
    planning_horizon: int = 50
    horizon_buffer: int = 20
    max_iterations: int = 100_000
    alpha: float = 0.2
    stuck_after: int = 100
    make_way: bool = False
    strict_swaps: bool = False
    tasks: TaskModel = "delivery"
    actions: ActionModel = "rotate"
    lanes: LaneRule = "two-way"
    delay_credit: float = 0.0
    right_of_way: int = 0
    shelf_cap: int = 0

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(msg)

        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("grid", "agents", "ticks", "seed", "planning_horizon", "horizon_buffer",
                          "max_iterations", "stuck_after", "right_of_way", "shelf_cap"):
                need(isinstance(v, int) and not isinstance(v, bool),
                     f"{f.name} must be an integer, got {v!r}")
            elif f.name in ("tau", "initial_karma", "min_balance", "delta_threshold", "alpha", "delay_credit"):
                need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                     f"{f.name} must be a finite number, got {v!r}")
        need(self.policy in POLICIES, f"unknown policy {self.policy!r} (choose {', '.join(POLICIES)})")
        need(1 <= self.grid <= 200, f"grid must be between 1 and 200, got {self.grid}")
        need(isinstance(self.map, str), f"map must be a map name or a map's text, got {self.map!r}")
        need(self.agents >= 1, f"agents must be at least 1, got {self.agents}")
        floor = self.world_map  # raises MapError (a ValueError) naming what is wrong
        need(self.agents <= floor.free,
             f"{self.agents} agents do not fit on the {floor.free} free cells of {floor.name}")
        need(self.ticks >= 0, f"ticks must not be negative, got {self.ticks}")
        need(self.seed >= 0, f"seed must not be negative, got {self.seed}")
        need(self.tau >= 0, f"tau must not be negative, got {self.tau}")
        need(0 <= self.delay_credit <= 1000, f"delay_credit must lie in [0, 1000], got {self.delay_credit}")
        need(self.payment in PAYMENTS, f"unknown payment rule {self.payment!r} (choose {', '.join(PAYMENTS)})")
        need(self.max_balance is None or (isinstance(self.max_balance, (int, float))
                                          and not isinstance(self.max_balance, bool)),
             f"max_balance must be a number or none, got {self.max_balance!r}")
        need(self.max_balance is None or self.max_balance >= self.min_balance,
             "max_balance must not be below min_balance")
        need(self.min_balance <= self.initial_karma and
             (self.max_balance is None or self.initial_karma <= self.max_balance),
             "initial_karma must lie within [min_balance, max_balance]")
        for name, kind, what in (("loop", Loop, "loop"), ("tasks", TaskModel, "task model"),
                                 ("lanes", LaneRule, "lane rule"),
                                 ("step_order", StepOrderName, "step order"),
                                 ("streams", StreamMode, "stream mode"), ("planner", PlannerMode, "planner")):
            choices = get_args(kind)
            need(getattr(self, name) in choices,
                 f"unknown {what} {getattr(self, name)!r} (choose {', '.join(choices[:-1])} or {choices[-1]})")
        need(1 <= self.planning_horizon <= 1000, "planning_horizon must be between 1 and 1000")
        need(0 <= self.horizon_buffer <= 1000, "horizon_buffer must be between 0 and 1000")
        need(self.max_iterations >= 1, "max_iterations must be at least 1")
        need(0 <= self.alpha <= 1, f"alpha must lie in [0, 1], got {self.alpha}")
        need(self.tasks == "delivery" or self.streams == "keyed",
             "lifelong tasks need keyed streams (reference streams reproduce the paper's pickup-and-delivery runs)")
        need(self.actions in ACTION_MODELS,
             f"unknown action model {self.actions!r} (choose {' or '.join(ACTION_MODELS)})")
        need(self.actions == "rotate" or not self.exact_planner,
             "4-connected moves need the fast planner (the exact planner and reference streams reproduce the "
             "paper's rotating robots)")
        need(isinstance(self.make_way, bool), f"make_way must be true or false, got {self.make_way!r}")
        need(isinstance(self.strict_swaps, bool), f"strict_swaps must be true or false, got {self.strict_swaps!r}")
        need(0 <= self.right_of_way <= 1_000_000,
             f"right_of_way must be between 0 and 1000000, got {self.right_of_way}")
        need(0 <= self.shelf_cap <= 1_000_000, f"shelf_cap must be between 0 and 1000000, got {self.shelf_cap}")
        need(1 <= self.stuck_after <= 1_000_000, f"stuck_after must be between 1 and 1000000, got {self.stuck_after}")

    @property
    def size(self) -> int:
        """Side of the paper's square, border included (a map's floor is :attr:`world_map`)."""
        return self.grid + 2

    @property
    def floor(self) -> int | Map:
        """What :func:`engine.grid.grid_of` builds the grid from: the square's side or the map."""
        return resolve(self.map) if self.map else self.size

    @property
    def world_map(self) -> Map:
        """The map of the run (the paper's square as a map if none is named)."""
        return resolve(self.map) if self.map else square(self.size)

    @property
    def map_name(self) -> str:
        """A short name of the floor for reports."""
        return resolve(self.map).name if self.map else f"{self.grid}x{self.grid}"

    @property
    def depth(self) -> int:
        """Reservation depth H (routes never exceed the horizon)."""
        return self.planning_horizon + self.horizon_buffer

    @property
    def exact_planner(self) -> bool:
        """Whether A* reproduces the reference code's heap order (slower)."""
        return self.planner == "exact" or (self.planner == "auto" and self.streams == "reference")

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping of every field (a later setting only when it is not its default)."""
        d = asdict(self)
        for k, default in _LATER.items():
            if d[k] == default:
                del d[k]
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimConfig:
        """Validated config from a mapping; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown setting(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        return cls(**data)
