"""The coordinator's state between two ticks: one struct that the brain runs on, that a journal
entry checkpoints and that a restarted coordinator resumes from.

It holds only what is open (tasks in the pool, poses, statuses, the latest committed
trajectories), so a checkpoint grows with the fleet, not with the run. Tasks already delivered
or lost live in the journal's entries, and the keyed random streams need no saved state.
"""

from __future__ import annotations

import msgspec

from karma_dmapf.engine.tasks import TaskRecord
from karma_dmapf.protocol import messages as m


class CoordinatorState(msgspec.Struct):
    """Everything the coordinator knows at the end of a tick."""

    tick: int = 0
    live: set[int] = msgspec.field(default_factory=set)  # agents still in the run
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

    def copy(self) -> CoordinatorState:
        """An independent copy (a checkpoint: later ticks change none of its parts)."""
        return _decoder.decode(_encoder.encode(self))


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(CoordinatorState)
