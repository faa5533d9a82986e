"""The one validated configuration of a run (POGEMA-style: validate once at the boundary)."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from engine.negotiation import PAYMENT_RULES, POLICIES

Loop = Literal["benchmark", "delay"]
StepOrder = Literal["v2", "v1"]

#: One line of help per field; the CLI and the TOML reader use the same text.
FIELD_HELP = {
    "policy": "negotiation policy: " + ", ".join(POLICIES),
    "grid": "base grid side B (the simulated grid is B + 2, border included)",
    "agents": "number of robots",
    "ticks": "number of simulated steps T",
    "seed": "run seed",
    "tau": "Karma influence τ",
    "initial_karma": "initial Karma balance",
    "payment": "Karma payment rule: peer (Eq. 6) or society (all others pay the yielder)",
    "min_balance": "lowest Karma balance a payment may leave",
    "max_balance": "highest Karma balance a payment may reach (none: unbounded)",
    "delta_threshold": "Karma decision threshold δ",
    "loop": "benchmark (n initial tasks) or delay (no initial tasks)",
    "step_order": "v2 (close, top up, assign, plan) or v1 (the paper's plan, top up, assign, close)",
    "streams": "keyed (named streams, as real processes use) or reference (one generator, bit-exact)",
    "planner": "A* tie-breaking: auto (exact with reference streams, fast otherwise), exact or fast",
    "planning_horizon": "A* planning horizon (actions)",
    "horizon_buffer": "extra reservation depth beyond the horizon",
    "max_iterations": "A* pop limit per search",
    "alpha": "weight of a task's waiting time in the assignment cost",
}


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
        g = config.size
        if len(self.agents) != config.agents:
            raise ValueError(f"layout has {len(self.agents)} agents, the configuration {config.agents}")
        seen = set()
        for x, y, h in self.agents:
            if not (0 <= x < g and 0 <= y < g) or h not in (0, 1, 2, 3):
                raise ValueError(f"agent pose {(x, y, h)} is off the {g}x{g} grid or has no valid heading")
            if (x, y) in seen:
                raise ValueError(f"two agents start on {(x, y)}")
            seen.add((x, y))
        for a, b in self.tasks:
            for x, y in (a, b):
                if not (0 < x < g - 1 and 0 < y < g - 1):
                    raise ValueError(f"task cell {(x, y)} is on the border or off the grid")
            if a == b:
                raise ValueError(f"task pickup and delivery are the same cell {a}")


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines one run; equal configs give equal runs."""

    policy: str = "karma"
    grid: int = 10
    agents: int = 30
    ticks: int = 100
    seed: int = 41
    tau: float = 0.15
    initial_karma: float = 20
    payment: str = "peer"
    min_balance: float = 0
    max_balance: float | None = None
    delta_threshold: float = 0.0
    loop: str = "benchmark"
    step_order: str = "v2"
    streams: str = "keyed"
    planner: str = "auto"
    planning_horizon: int = 50
    horizon_buffer: int = 20
    max_iterations: int = 100_000
    alpha: float = 0.2

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(msg)

        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("grid", "agents", "ticks", "seed", "planning_horizon", "horizon_buffer",
                          "max_iterations"):
                need(isinstance(v, int) and not isinstance(v, bool),
                     f"{f.name} must be an integer, got {v!r}")
            elif f.name in ("tau", "initial_karma", "min_balance", "delta_threshold", "alpha"):
                need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                     f"{f.name} must be a finite number, got {v!r}")
        need(self.policy in POLICIES, f"unknown policy {self.policy!r} (choose {', '.join(POLICIES)})")
        need(1 <= self.grid <= 200, f"grid must be between 1 and 200, got {self.grid}")
        need(self.agents >= 1, f"agents must be at least 1, got {self.agents}")
        need(self.agents <= self.size * self.size,
             f"{self.agents} agents do not fit on a {self.size}x{self.size} grid")
        need(self.ticks >= 0, f"ticks must not be negative, got {self.ticks}")
        need(self.seed >= 0, f"seed must not be negative, got {self.seed}")
        need(self.tau >= 0, f"tau must not be negative, got {self.tau}")
        need(self.payment in PAYMENT_RULES, f"unknown payment rule {self.payment!r} (choose peer or society)")
        need(self.max_balance is None or (isinstance(self.max_balance, (int, float))
                                          and not isinstance(self.max_balance, bool)),
             f"max_balance must be a number or none, got {self.max_balance!r}")
        need(self.max_balance is None or self.max_balance >= self.min_balance,
             "max_balance must not be below min_balance")
        need(self.min_balance <= self.initial_karma and
             (self.max_balance is None or self.initial_karma <= self.max_balance),
             "initial_karma must lie within [min_balance, max_balance]")
        need(self.loop in ("benchmark", "delay"), f"unknown loop {self.loop!r} (choose benchmark or delay)")
        need(self.step_order in ("v2", "v1"), f"unknown step order {self.step_order!r} (choose v2 or v1)")
        need(self.streams in ("keyed", "reference"),
             f"unknown stream mode {self.streams!r} (choose keyed or reference)")
        need(self.planner in ("auto", "exact", "fast"),
             f"unknown planner {self.planner!r} (choose auto, exact or fast)")
        need(1 <= self.planning_horizon <= 1000, "planning_horizon must be between 1 and 1000")
        need(0 <= self.horizon_buffer <= 1000, "horizon_buffer must be between 0 and 1000")
        need(self.max_iterations >= 1, "max_iterations must be at least 1")
        need(0 <= self.alpha <= 1, f"alpha must lie in [0, 1], got {self.alpha}")

    @property
    def size(self) -> int:
        """Side of the simulated grid, border included."""
        return self.grid + 2

    @property
    def depth(self) -> int:
        """Reservation depth H (routes never exceed the horizon)."""
        return self.planning_horizon + self.horizon_buffer

    @property
    def exact_planner(self) -> bool:
        """Whether A* reproduces the reference code's heap order (slower)."""
        return self.planner == "exact" or (self.planner == "auto" and self.streams == "reference")

    @property
    def negotiates(self) -> bool:
        """Whether planners negotiate (every policy but token passing)."""
        return self.policy != "token_passing"

    @property
    def karma_reset(self) -> bool:
        """Trip Karma: balances reset to the initial value at every pickup."""
        return self.policy == "trip_karma"

    @property
    def uses_karma(self) -> bool:
        """Whether balances move at all."""
        return self.policy in ("karma", "trip_karma")

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping of every field."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimConfig:
        """Validated config from a mapping; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown setting(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        return cls(**data)


class OneLineParser(argparse.ArgumentParser):
    """The parser of every karma command: a bad option is one line on stderr and exit code 2."""

    def error(self, message: str) -> None:  # no usage dump, no traceback
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def add_viewer_arguments(parser, record_metavar: str = "FILE.rrd", record_help: str = "write a recording") -> None:
    """Where a Rerun view goes (karma-sim and karma-viz; the viewer itself is imported only when used)."""
    g = parser.add_argument_group("Rerun viewer (needs the viz extra: pip install 'karma-dmapf[viz]')")
    out = g.add_mutually_exclusive_group()
    out.add_argument("--record", metavar=record_metavar, help=record_help)
    out.add_argument("--spawn", action="store_true", help="stream live to a newly started viewer")
    out.add_argument("--serve", action="store_true", help="serve live over gRPC for viewers to connect")
    out.add_argument("--connect-viewer", metavar="URL", help="stream live to a viewer at this gRPC URL")


def add_config_arguments(parser, skip: tuple[str, ...] = ()) -> None:
    """One command-line option per SimConfig field (``--planning-horizon`` for planning_horizon)."""
    for f in fields(SimConfig):
        if f.name in skip:
            continue
        kind = {"int": int, "float": float}.get(str(f.type).split(" ")[0], None)
        if f.name in ("tau", "initial_karma", "min_balance", "delta_threshold", "alpha", "max_balance"):
            kind = float
        elif f.name in ("grid", "agents", "ticks", "seed", "planning_horizon", "horizon_buffer", "max_iterations"):
            kind = int
        else:
            kind = str
        parser.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=kind, default=None,
                            help=FIELD_HELP.get(f.name, f.name))


def config_from_args(args) -> SimConfig:
    """The SimConfig of the options that were given (others keep their defaults)."""
    given = {f.name: getattr(args, f.name) for f in fields(SimConfig)
             if getattr(args, f.name, None) is not None}
    return SimConfig(**given)


def config_to_args(config: SimConfig, skip: tuple[str, ...] = ("agents",)) -> list[str]:
    """The command-line options that give ``config`` back (the inverse of config_from_args)."""
    out: list[str] = []
    for k, v in config.to_dict().items():
        if k not in skip and v is not None:
            out += ["--" + k.replace("_", "-"), str(v)]
    return out
