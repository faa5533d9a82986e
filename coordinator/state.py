"""The coordinator's state: what it knows between two ticks, where it is in the run, and what
the tick under way collects.

:class:`CoordinatorState` is the one struct that the brain and its rooms (the task desk, the
planning turns, the fault handler, the recovery, the outcome) run on, that a journal entry
checkpoints and that a restarted coordinator resumes from. It holds only what is open (tasks in
the pool, poses, statuses, the latest committed trajectories), so a checkpoint grows with the
fleet, not with the run. Tasks already delivered or lost live in the journal's entries (and in
:class:`RunBooks` while the run goes on), and the keyed random streams need no saved state.

The rooms keep a reference to each of these objects for the whole run, so a new tick or a
resumed checkpoint changes them in place instead of replacing them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import Enum

import msgspec

from karma_dmapf.engine.results import AgentRecord, NegotiationRecord, TaskEvent, TickRecord, ViolationRecord
from karma_dmapf.engine.steps import Stage
from karma_dmapf.engine.tasks import TaskRecord
from karma_dmapf.protocol import messages as m


class CoordinatorState(msgspec.Struct):
    """Everything the coordinator knows at the end of a tick."""

    tick: int = 0
    live: set[int] = msgspec.field(default_factory=set)  # agents still in the run
    # agents of ``live`` whose process is gone: taken out where a stop of the simulator's would
    # be (the end of the STATES phase of the first tick they did not report), or at once if the
    # tick needs something of them before (an answer, a turn, a bid, a route)
    dying: set[int] = msgspec.field(default_factory=set)
    ghost_cells: dict[int, int] = msgspec.field(default_factory=dict)  # cell -> the stopped agent on it
    trajectories: dict[int, m.Trajectory] = msgspec.field(default_factory=dict)  # latest committed
    freeze: bool = False  # an agent stopped: everyone holds still before the next Tick
    pose_tick: int = 0  # the tick the poses were reported at
    last_task_id: int = 0
    tasks: list[TaskRecord] = msgspec.field(default_factory=list)  # the pool, in its order
    states: dict[int, m.State] = msgspec.field(default_factory=dict)  # this tick's reports
    status: dict[int, int] = msgspec.field(default_factory=dict)
    poses: dict[int, tuple[int, int, int]] = msgspec.field(default_factory=dict)
    versions: dict[int, int] = msgspec.field(default_factory=dict)  # latest trajectory version per agent
    cases: dict[str, int] = msgspec.field(default_factory=dict)  # negotiation cases so far
    last_calls: dict[int, int] = msgspec.field(default_factory=dict)  # A* calls each agent last reported
    owed: dict[int, int] = msgspec.field(default_factory=dict)  # what the next Tick's ``expect`` must say
    ledger: dict[int, float] = msgspec.field(default_factory=dict)  # every balance, as the audit settled it
    # per agent with a goal: [task, picked (0/1), the closest it came (actions), the tick it last came closer]
    progress: dict[int, list[int]] = msgspec.field(default_factory=dict)
    stuck: list[list[int]] = msgspec.field(default_factory=list)  # [agent, since, until (-1: still stuck)]
    stopped: list[list[int]] = msgspec.field(default_factory=list)  # [agent, tick it was taken out]

    def copy(self) -> CoordinatorState:
        """An independent copy (a checkpoint: later ticks change none of its parts)."""
        return _decoder.decode(_encoder.encode(self))

    def take(self, checkpoint: CoordinatorState) -> None:
        """Become an independent copy of ``checkpoint``, in place (the rooms keep this object)."""
        fresh = checkpoint.copy()
        for name in self.__struct_fields__:
            setattr(self, name, getattr(fresh, name))

    def routes_behind_states(self) -> list[int]:
        """Agents whose State names a route the coordinator has not heard yet (the State waits for it)."""
        # An agent publishes its route and then its State under different keys, which a network may
        # reorder (after a Freeze nothing else makes the tick wait for the route): the State is
        # judged when its route is here, or the agent is stopped when the phase times out.
        return [a for a in sorted(self.live) if a in self.states and a in self.trajectories
                and self.states[a].version > self.trajectories[a].version]


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(CoordinatorState)


class Phase(Enum):
    """Where the coordinator is in the run."""

    NEW = "new"  # nothing sent yet
    STARTING = "starting"  # Start sent; waiting for every agent's start trajectory
    STATES = "states"  # Tick sent; waiting for every State
    ACKS = "acks"  # tasks handed out; waiting for every AssignAck
    PLANNING = "planning"  # one planning turn after the other; waiting for its PlanDone
    ROUTES = "routes"  # the tick is over; waiting for the routes it committed before the next Tick
    ENDING = "ending"  # End sent; waiting for every Report
    DONE = "done"  # the result is in
    RESUMED = "resumed"  # rebuilt from a journal; the next call starts the tick again


@dataclass
class TickScratch:
    """What one tick collects on its way (never journaled: a resumed tick starts it afresh)."""

    stages: list[Stage] = field(default_factory=list)  # stages still to run after the current one
    assigned: list[int] = field(default_factory=list)  # tasks handed out, awaiting their AssignAcks
    acks: dict[int, m.AssignAck] = field(default_factory=dict)
    order: list[int] = field(default_factory=list)  # the planners, in turn order
    turn: int = 0  # turns handed out so far
    events: list[TaskEvent] = field(default_factory=list)
    negotiations: list[NegotiationRecord] = field(default_factory=list)
    restores: list[tuple[int, int]] = field(default_factory=list)
    violations: list[ViolationRecord] = field(default_factory=list)
    delivered: list[TaskRecord] = field(default_factory=list)
    lost: list[TaskRecord] = field(default_factory=list)
    task_rng: object = None
    done: m.PlanDone | None = None  # a turn's end, held until what it sent has been overheard

    def record(self, tick: int, states: dict[int, m.State]) -> TickRecord:
        """The tick's event record, with every agent's State of ``states`` in id order."""
        agents = [AgentRecord(a, st.x, st.y, st.heading, st.status, st.task, st.version, st.remaining,
                              st.balance, st.astar_calls)
                  for a, st in sorted(states.items())]
        return TickRecord(tick, list(self.order), agents, self.events, self.negotiations, self.restores,
                          self.violations)

    def restart(self, events: list[TaskEvent]) -> None:
        """Empty, for a new tick, but for ``events`` (what the new tick reports already)."""
        # every part a new object: a finished tick's record keeps its own lists
        fresh = TickScratch(events=events)
        for f in fields(self):
            setattr(self, f.name, getattr(fresh, f.name))


@dataclass
class RunBooks:
    """The run's books beyond the open state: tasks by id, delivered, lost; violations; tick records."""

    by_id: dict[int, TaskRecord] = field(default_factory=dict)
    completed: dict[int, list[TaskRecord]] = field(default_factory=dict)  # agent -> the tasks it delivered
    lost: list[TaskRecord] = field(default_factory=list)
    violations: list[ViolationRecord] = field(default_factory=list)
    records: list[TickRecord] = field(default_factory=list)
