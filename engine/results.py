"""What a run produces: the per-tick event record (DESIGN.md "Algorithm 1 over the wire") and
the run's result.

The event record is the engine's own output, in a fixed order, compared between the simulator
and real processes; it travels to viewers and into the coordinator's journal as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.types import INF


class AgentRecord(msgspec.Struct, frozen=True, array_like=True):
    """One agent's line in a tick's event record."""

    agent: int
    x: int
    y: int
    heading: int
    status: int
    task: int | None
    version: int
    remaining: int
    balance: float
    astar_calls: int


class TaskEvent(msgspec.Struct, frozen=True, array_like=True):
    """Something that happened to a task: spawned, assigned, picked, delivered, returned, lost."""

    kind: str
    task: int
    agent: int | None
    a: int = 0  # spawned: pickup cell; assigned: min pickup time; picked: min task time
    b: int = 0  # spawned: delivery cell


class NegotiationRecord(msgspec.Struct, frozen=True, array_like=True):
    """One negotiation as both sides saw it (an infeasible Δ is None)."""

    planner: int
    other: int
    round: int
    delta_i: int | None
    delta_j: int | None
    alternative: bool
    idle: bool
    coin: bool | None
    other_yields: bool
    payment: float  # what the planner paid the other (negative: received); 0 under a levy

    def case(self) -> str:
        """The reference's negotiation-case counter key (MODEL.md §10)."""
        return case_key(self.idle, INF if self.delta_i is None else self.delta_i, self.alternative,
                        self.other_yields)


class ViolationRecord(msgspec.Struct, frozen=True, array_like=True):
    """A safety violation."""

    kind: str
    agents: list[int]
    x: int
    y: int


class TickRecord(msgspec.Struct, frozen=True):
    """The engine's event record of one tick, compared between simulator and processes."""

    tick: int
    order: list[int]
    agents: list[AgentRecord]
    tasks: list[TaskEvent]
    negotiations: list[NegotiationRecord]
    restores: list[tuple[int, int]]
    violations: list[ViolationRecord]


def case_key(j_idle: bool, delta_i: int, j_has_alternative: bool, other_yields: bool) -> str:
    """The reference's negotiation-case counter key (MODEL.md §10)."""
    return (
        f"{'idle' if j_idle else 'busy'} other, "
        f"self {'infeasible' if delta_i == INF else 'feasible'}, "
        f"other {'feasible' if j_has_alternative else 'infeasible'}, "
        f"{'other' if other_yields else 'self'} yields"
    )


@dataclass
class RunResult:
    """Everything a run produced."""

    config: SimConfig
    metrics: dict[str, float]
    karma_balances: list[float]
    negotiation_cases: dict[str, int]
    violations: list[ViolationRecord]
    starving: list[int]
    records: list[TickRecord] = field(default_factory=list)
    #: robots that came no closer to their goal for ``stuck_after`` ticks: agent, since (the last
    #: tick it came closer), until (when it came closer again; None: still stuck at the end)
    stuck: list[dict] = field(default_factory=list)
    lost_tasks: int = 0
    wall_seconds: float = 0.0
    message_counts: dict[str, int] = field(default_factory=dict)
    #: completed tasks per agent, in the order agents first delivered (the metrics' order)
    completed: dict[int, list] = field(default_factory=dict)
    #: messages the coordinator turned away, per "kind: reason"
    rejected: dict[str, int] = field(default_factory=dict)
    #: contradictions the coordinator's audit found, each agent then taken out like a stopped one
    faults: list[dict] = field(default_factory=list)
    #: ticks before which the committed routes would have made robots meet (everyone held still)
    interlocks: int = 0
    #: how the run departed from the lockstep model: timeouts, stopped agents, faults, interlocks,
    #: messages turned away (all 0: it ran as the model says)
    departures: dict[str, int] = field(default_factory=dict)
    #: every robot taken out of the run, [agent, tick]: stopped, killed, lost or faulted (``faults``
    #: says which were faults); ``karma-sim --stop TICK:AGENT`` runs the same stops in the simulator
    stopped: list[list[int]] = field(default_factory=list)
    #: what agents said of themselves and nobody checked (over processes: each agent's transport
    #: counters and refusals from its final Report, and the A* searches it says it made, which the
    #: metric "A* Calls" sums, each bounded; by agent id), apart from the run's own accounts
    self_reported: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def stuck_robots(self) -> int:
        """Robots that got stuck at some time in the run (each counted once)."""
        return len({e["agent"] for e in self.stuck})

    @property
    def stuck_at_end(self) -> int:
        """Robots still stuck when the run ended (the world did not recover them)."""
        return sum(1 for e in self.stuck if e["until"] is None)

    @property
    def throughput(self) -> float:
        """Tasks delivered per tick (the lifelong-MAPF literature's throughput)."""
        return self.metrics["Completed Tasks"] / self.config.ticks if self.config.ticks else 0.0

    @property
    def departed(self) -> bool:
        """Whether anything made the run depart from the lockstep model."""
        return any(self.departures.values())

    def departures_line(self) -> str:
        """The departures in a few words ('' when there were none)."""
        return ", ".join(f"{n} {what}" for what, n in self.departures.items() if n)

    def row(self) -> dict:
        """The reference's per-run row: metrics plus balances and case counts."""
        out = dict(self.metrics)
        out["astar_calls"] = int(self.metrics["A* Calls"])
        out["throughput"] = self.throughput
        out["karma_balances"] = list(self.karma_balances)
        out["negotiation_cases"] = dict(self.negotiation_cases)
        out["violations"] = len(self.violations)
        out["starving_agents"] = list(self.starving)
        out["stuck"] = list(self.stuck)
        out["stuck_at_end"] = self.stuck_at_end
        out["departed"] = self.departed
        out["departures"] = dict(self.departures)
        out["faults"] = list(self.faults)
        out["rejected"] = dict(self.rejected)
        out["stopped"] = [list(s) for s in self.stopped]
        out["self_reported"] = {a: dict(c) for a, c in self.self_reported.items()}
        return out
