"""The one validated configuration of a run (POGEMA-style: validate once at the boundary).

Each setting is declared once, as a field of :class:`SimConfig` made by :func:`setting`: its
type (the annotation), default, one line of help, whether the paper has it, its range and
whether a map's profile may set it. The command-line options (``cli/options.py``), the TOML
readers (``sim/scenario.py``, ``experiments/spec.py``), the checks below and :meth:`SimConfig.to_dict`
are derived from that declaration: a new setting is one entry here plus the code that uses it.
"""

from __future__ import annotations

import math
import typing
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, get_args

from karma_dmapf.engine import profiles
from karma_dmapf.engine.karma import PAYMENTS, PaymentName
from karma_dmapf.engine.maps import BUILTIN, Map, resolve, square
from karma_dmapf.engine.policies import POLICIES, PolicyName
from karma_dmapf.engine.steps import STEP_ORDERS, StepOrderName
from karma_dmapf.engine.streams import StreamMode
from karma_dmapf.engine.traffic.lanes import LaneRule
from karma_dmapf.engine.types import ACTION_MODELS

Loop = Literal["benchmark", "delay"]
TaskModel = Literal["delivery", "lifelong"]
PlannerMode = Literal["auto", "exact", "fast"]
ActionModel = Literal["rotate", "4-connected"]
if tuple(ACTION_MODELS) != get_args(ActionModel):  # one list of names, checked where it is written
    raise RuntimeError("ActionModel and engine.types.ACTION_MODELS must name the same models in the same order")


def setting(default: Any, help: str, *, paper: bool = True, lo: float | None = None, hi: float | None = None,
            what: str = "", profiled: bool = False) -> Any:
    """One setting: its default, help, whether the paper has it (``paper=False``: a later one, left out
    of :meth:`SimConfig.to_dict` at its default so the paper's configurations keep their digests),
    the range ``[lo, hi]`` a number must lie in, the name of its choices in errors (``what``), and
    whether a map's profile may set it (then the field holds None until the profile is applied)."""
    meta = {"help": help, "paper": paper, "lo": lo, "hi": hi, "what": what, "profiled": profiled,
            "default": default}
    return field(default=None if profiled else default, metadata=meta)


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

    policy: PolicyName = setting("karma", "negotiation policy: " + ", ".join(POLICIES), what="policy")
    grid: int = setting(10, "base grid side B (the simulated grid is B + 2, border included); ignored with a map",
                        lo=1, hi=200)
    map: str = setting("", "the floor: '' for the paper's square, a built-in map (" + ", ".join(BUILTIN)
                       + ") or a map file", paper=False)
    agents: int = setting(30, "number of robots", lo=1)
    ticks: int = setting(100, "number of simulated steps T", lo=0)
    seed: int = setting(41, "run seed", lo=0)
    tau: float = setting(0.15, "Karma influence τ", lo=0)
    initial_karma: float = setting(20, "initial Karma balance")
    payment: PaymentName = setting("peer", "Karma payment rule: " + ", ".join(PAYMENTS)
                                   + " (peer: Eq. 6; society: all others pay the yielder)", what="payment rule")
    min_balance: float = setting(0, "lowest Karma balance a payment may leave")
    max_balance: float | None = setting(None, "highest Karma balance a payment may reach (none: unbounded)")
    delta_threshold: float = setting(0.0, "Karma decision threshold δ")
    loop: Loop = setting("benchmark", "benchmark (n initial tasks) or delay (no initial tasks)", what="loop")
    step_order: StepOrderName = setting("v2", "; ".join(f"{o.name} ({o.summary})" for o in STEP_ORDERS.values()),
                                        what="step order")
    streams: StreamMode = setting("keyed", "keyed (named streams, as real processes use) or reference (one "
                                  "generator, bit-exact)", what="stream mode")
    planner: PlannerMode = setting("auto", "A* tie-breaking: auto (exact with reference streams, fast otherwise), "
                                   "exact or fast", what="planner")
    planning_horizon: int = setting(50, "A* planning horizon (actions)", lo=1, hi=1000, profiled=True)
    horizon_buffer: int = setting(20, "extra reservation depth beyond the horizon", lo=0, hi=1000)
    max_iterations: int = setting(100_000, "A* pop limit per search", lo=1)
    alpha: float = setting(0.2, "weight of a task's waiting time in the assignment cost", lo=0, hi=1)
    stuck_after: int = setting(100, "K: a robot with a goal that has come no closer to it for K ticks is reported "
                               "stuck", paper=False, lo=1, hi=1_000_000)
    make_way: bool = setting(False, "true: idle robots make way for everyone (token passing too) and look for a "
                             "parking cell beyond ±2 when none is free nearer (a fix of starvation at high "
                             "density; not the paper's)", paper=False, profiled=True)
    strict_swaps: bool = setting(False, "true: an alternative bid against a planner's path never swaps with it, "
                                 "also where that path shares a cell with a third robot (the paper's swap test "
                                 "misses those, and a bidder can then offer the same conflicting route until the "
                                 "negotiation's round cap; not the paper's)", paper=False, profiled=True)
    tasks: TaskModel = setting("delivery", "delivery (pickup and delivery tasks, Hungarian assignment: the "
                               "paper's) or lifelong (lifelong MAPF: every robot always has a goal, a new random "
                               "station as soon as it reaches one; no assignment)", paper=False, what="task model")
    actions: ActionModel = setting("rotate", "rotate (turn left, turn right, forward, wait: the paper's robots) or "
                                   "4-connected (one cell up, down, left or right, or wait, no rotation: "
                                   "MovingAI's and POGEMA's)", paper=False, what="action model")
    lanes: LaneRule = setting("two-way", "two-way (every move between free neighbours: the paper's) or one-way "
                              "(every corridor one cell wide is driven in one direction, neighbouring corridors "
                              "alternating; not the paper's)", paper=False, what="lane rule", profiled=True)
    delay_credit: float = setting(0.0, "κ: Karma a robot earns per tick of delay, credited when its task is "
                                  "delivered (0: the paper's Karma, which only payments move)", paper=False,
                                  lo=0, hi=1000)
    right_of_way: int = setting(0, "R: a robot with a goal that stands still and has come no closer to it for R "
                                "ticks claims the next free cells of its way, which nobody else may then plan "
                                "into until it drives (0: never; a fix of starvation where a stream of robots "
                                "never leaves a gap; not the paper's)", paper=False, lo=0, hi=1_000_000,
                                profiled=True)
    shelf_cap: int = setting(0, "N: an idle robot outside the shelf area gets a task only while fewer than N robots "
                             "are in it or bound for it (0: no cap; the robots above it wait outside; not the "
                             "paper's)", paper=False, lo=0, hi=1_000_000, profiled=True)
    profile: str = setting("auto", "the settings that come with the floor (maps/profiles.toml): auto (the map's "
                           "own: paper on the square, a built-in map's, warehouse on a map with shelves, open "
                           "without), or a profile's name; a setting given explicitly always wins", paper=False,
                           what="profile")
    #: The settings the profile gave, as (name, value): what a run reports as coming from its map.
    #: Neither this nor :attr:`filled` is a setting (never compared, never in :meth:`to_dict`);
    #: ``dataclasses.replace`` carries both, so that what was left unset is filled by the new
    #: configuration's profile while what was given stays.
    from_profile: tuple[tuple[str, Any], ...] = field(default=(), compare=False, repr=False)
    #: Every profiled setting that was left unset, as (name, value filled in): what a replace may fill anew.
    filled: tuple[tuple[str, Any], ...] = field(default=(), compare=False, repr=False)

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(msg)

        for f in fields(self):
            if f.name not in SETTINGS or f.name in PROFILED:
                continue
            check_setting(f.name, getattr(self, f.name))
        need(isinstance(self.map, str), f"map must be a map name or a map's text, got {self.map!r}")
        floor = self.world_map  # raises MapError (a ValueError) naming what is wrong
        self._apply_profile()
        need(self.agents <= floor.free,
             f"{self.agents} agents do not fit on the {floor.free} free cells of {floor.name}")
        need(self.max_balance is None or (isinstance(self.max_balance, (int, float))
                                          and not isinstance(self.max_balance, bool)
                                          and not math.isnan(self.max_balance)),
             f"max_balance must be a number or none, got {self.max_balance!r}")
        need(self.max_balance is None or self.max_balance >= self.min_balance,
             "max_balance must not be below min_balance")
        need(self.min_balance <= self.initial_karma and
             (self.max_balance is None or self.initial_karma <= self.max_balance),
             "initial_karma must lie within [min_balance, max_balance]")
        need(self.tasks == "delivery" or self.streams == "keyed",
             "lifelong tasks need keyed streams (reference streams reproduce the paper's pickup-and-delivery runs)")
        need(self.actions == "rotate" or not self.exact_planner,
             "4-connected moves need the fast planner (the exact planner and reference streams reproduce the "
             "paper's rotating robots)")

    def _apply_profile(self) -> None:
        """Fill the profiled settings left unset (or set by an earlier profile) from the floor's profile."""
        known = known_profiles()
        if not isinstance(self.profile, str) or (self.profile != "auto" and self.profile not in known):
            raise ValueError(f"unknown profile {self.profile!r} (choose auto or {', '.join(known)})")
        given = self._profile_values()
        earlier = dict(self.filled)
        applied, filled = [], []
        for name in PROFILED:
            value = getattr(self, name)
            if value is None or (name in earlier and earlier[name] == value):
                value = given.get(name, _DEFAULTS[name])
                object.__setattr__(self, name, value)
                filled.append((name, value))
                if name in given:
                    applied.append((name, value))
            check_setting(name, value)
        object.__setattr__(self, "from_profile", tuple(applied))
        object.__setattr__(self, "filled", tuple(filled))

    def _profile_values(self) -> typing.Mapping[str, Any]:
        return known_profiles()[self.profile_name]

    @property
    def profile_name(self) -> str:
        """The profile the run uses (``auto`` resolved to the floor's own)."""
        if self.profile != "auto":
            return self.profile
        if not self.map:
            return profiles.PAPER
        return profiles.profile_for(self.map, resolve(self.map), known_profiles())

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

    def profile_line(self) -> str:
        """One line saying which settings came from the floor's profile (empty when none did)."""
        if not self.from_profile:
            return "" if self.profile == "auto" else f"settings from profile {self.profile}: none"
        shown = " ".join(f"{k}={_show(v)}" for k, v in self.from_profile)
        return f"settings from profile {self.profile_name}: {shown}"

    def profile_row(self) -> dict[str, Any]:
        """What a result file says of the profile: its name and the settings it gave."""
        return {"profile": self.profile_name, "from_profile": dict(self.from_profile)}

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping of every setting that :meth:`from_dict` needs to give this config back: a later
        setting is left out at its paper default unless the profile would give it another value."""
        d = asdict(self)
        del d["from_profile"], d["filled"]
        given = self._profile_values()
        for name, meta in _META.items():
            if not meta["paper"] and d[name] == meta["default"] and given.get(name, meta["default"]) == d[name]:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimConfig:
        """Validated config from a mapping; unknown keys are an error."""
        unknown = sorted(set(data) - set(SETTINGS))
        if unknown:
            raise ValueError(f"unknown setting(s): {', '.join(unknown)} (known: {', '.join(sorted(SETTINGS))})")
        return cls(**data)


def _show(value: Any) -> str:
    """A value as a user writes it: true/false, 1000000 (not 1e+06)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def check_setting(name: str, v: Any) -> None:
    """Raise ValueError unless ``v`` fits the setting's declared type, choices and range."""
    hint, meta = _HINTS[name], _META[name]
    if typing.get_origin(hint) is Literal:
        choices = get_args(hint)
        if v not in choices:
            listed = f"{', '.join(choices[:-1])} or {choices[-1]}" if len(choices) > 1 else choices[0]
            raise ValueError(f"unknown {meta['what'] or name} {v!r} (choose {listed})")
        return
    if hint is bool:
        if not isinstance(v, bool):
            raise ValueError(f"{name} must be true or false, got {v!r}")
        return
    if hint is int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise ValueError(f"{name} must be an integer, got {v!r}")
    elif hint is float:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    else:
        return
    lo, hi = meta["lo"], meta["hi"]
    if lo is not None and hi is not None and not lo <= v <= hi:
        raise ValueError(f"{name} must be between {_show(lo)} and {_show(hi)}, got {v}")
    if lo is not None and hi is None and v < lo:
        raise ValueError(f"{name} must not be negative, got {v}" if lo == 0 else
                         f"{name} must be at least {_show(lo)}, got {v}")


#: Each setting's type, read once from the annotations (the checks and the CLI go by it).
_HINTS: dict[str, Any] = typing.get_type_hints(SimConfig)
#: The settings, in declaration order (every field but :attr:`SimConfig.from_profile`).
SETTINGS: tuple[str, ...] = tuple(f.name for f in fields(SimConfig) if f.metadata)
_META = {f.name: f.metadata for f in fields(SimConfig) if f.metadata}
_DEFAULTS = {name: meta["default"] for name, meta in _META.items()}
#: The settings a map's profile may set, in declaration order.
PROFILED: tuple[str, ...] = tuple(name for name, meta in _META.items() if meta["profiled"])
#: One line of help per setting; the CLI and the TOML reader use the same text.
FIELD_HELP = {name: meta["help"] for name, meta in _META.items()}


def known_profiles():
    """The shipped profiles by name (maps/profiles.toml), checked against these settings."""
    return profiles.load(frozenset(PROFILED), check_setting)
