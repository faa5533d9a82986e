"""Every message of the system, one frozen msgspec Struct each, in one tagged union.

Coordinator id is 0; agents are 1..n; ``ALL`` addresses everyone. Every message carries the
protocol version, the run id, the tick, the sender and the sender's sequence number, so
receivers can drop duplicates, stale ticks and foreign runs. Infeasible costs travel as
``None`` (never a magic number). The event record's structs are the engine's
(:mod:`engine.results`).

A *fleet vector* (``versions`` of a Turn or an Offer, every ``expect`` but an Offer's) is a
list with agent ``a``'s entry at index ``a - 1`` (an empty list: all zero). Dense, so that a
message built each planning turn is a copy of one list, not n pairs to sort and compare, which
took a large share of a 1 000-robot run's time (docs/benchmarks.md, "Where the time goes").
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from karma_dmapf.engine.maps import MAX_SIDE
from karma_dmapf.engine.results import NegotiationRecord

PROTOCOL_VERSION = 3  # 3: fleet vectors instead of (agent, n) pairs; a turn's own versions
#: Addresses: the coordinator, and everyone (a broadcast, never echoed to its sender).
COORDINATOR = 0
ALL = -1
VIEWER = -2  # a viewer's id: it listens and sends nothing


def entry(vector: list[int], agent: int) -> int:
    """Agent ``agent``'s entry of a fleet vector (0 in an empty one)."""
    return vector[agent - 1] if len(vector) >= agent else 0


class Message(msgspec.Struct, frozen=True, kw_only=True, tag_field="type"):
    """Header common to every message."""

    v: int = PROTOCOL_VERSION
    run: str = ""
    tick: int
    sender: int
    seq: int = 0


class AgentPose(msgspec.Struct, frozen=True, array_like=True):
    """An agent's spawn pose."""

    agent: int
    x: int
    y: int
    heading: int


#: The longest name in a message's table, and the most entries of an agent's counters.
MAX_NAME = 64
MAX_COUNTS = 64
#: A name in a message's table (a setting, a counter): short, so that no table can grow a result.
Name = Annotated[str, msgspec.Meta(max_length=MAX_NAME)]
#: A setting's value in a Start: a scalar, never a container (nothing to nest a decoder into),
#: the longest a map's text (MAX_SIDE rows of MAX_SIDE cells and a header).
SettingValue = Annotated[str, msgspec.Meta(max_length=(MAX_SIDE + 1) * MAX_SIDE + 256)] | int | float | bool | None
#: A table of counters an agent reports: a few dozen names at most.
Counts = Annotated[dict[Name, int], msgspec.Meta(max_length=MAX_COUNTS)]


class Start(Message, tag=True):
    """Coordinator → all: the run's configuration and every agent's spawn pose."""

    config: Annotated[dict[Name, SettingValue], msgspec.Meta(max_length=64)]
    poses: list[AgentPose]


class Claim(msgspec.Struct, frozen=True, array_like=True):
    """A robot's right of way for one tick (:mod:`engine.traffic.right_of_way`): cells nobody else may
    plan into where no committed route holds them."""

    agent: int
    cells: list[tuple[int, int]]


class Tick(Message, tag=True):
    """Coordinator → all: execute one action and report your state, once you have received the
    ``expect`` messages owed to you from the previous tick (coordinator orders and negotiation
    outcomes: over a network, messages of different keys or senders can overtake each other);
    a fleet vector. ``claims``: the right of way in this tick's planning."""

    expect: list[int] = []
    claims: list[Claim] = []


class State(Message, tag=True):
    """Agent → coordinator: pose and status after this tick's action."""

    x: int
    y: int
    heading: int
    status: int
    task: int | None
    remaining: int
    balance: float
    version: int
    at_delivery: bool = False
    picked: int | None = None  # task picked up in this tick's action
    min_task: int = 0  # its unobstructed delivery time, when picked
    astar_calls: int = 0  # cumulative counted A* calls of this agent


class Trajectory(Message, tag=True):
    """Agent → all: a newly committed route from the pose at ``t0``."""

    agent: int
    version: int
    t0: int
    x: int
    y: int
    heading: int
    actions: list[int]


class Release(Message, tag=True):
    """Coordinator → agent: your delivery is booked, or your task is cancelled because the
    robot ``stopped`` now blocks its cells (its Gone, broadcast on another key, may come after
    this); you are idle. ``delay``: the task's delay as booked (its Karma credit under a
    delay-credit rule)."""

    agent: int
    task: int
    delay: int = 0
    stopped: int = 0  # 0: a delivery


class Assign(Message, tag=True):
    """Coordinator → agent: drive this task."""

    agent: int
    task: int
    pickup_x: int
    pickup_y: int
    delivery_x: int
    delivery_y: int


class AssignAck(Message, tag=True):
    """Agent → coordinator: the task's unobstructed times as the agent measured them."""

    task: int
    status: int
    min_pickup: int
    picked: bool
    min_task: int


class Turn(Message, tag=True):
    """Coordinator → agent: your planning turn in this tick; plan once your cache holds at
    least these trajectory versions (every one the coordinator has booked), and once you have
    the orders and outcomes of this tick counted in ``expect`` for you. ``expect`` holds every
    agent's count so far (a planner's Offer passes its partner's on): messages of different
    senders may overtake each other, and an answer must not come from a stale state. Both
    are fleet vectors."""

    agent: int
    index: int
    versions: list[int] = []
    expect: list[int] = []


class PlanDone(Message, tag=True):
    """Agent → coordinator: my turn is over; ``versions``: the (agent, version) pairs of the
    routes my turn committed (mine, my partners' alternatives, the routes I restored), which
    the next Turn must require."""

    agent: int
    route_len: int
    versions: list[tuple[int, int]]
    negotiations: list[NegotiationRecord]
    restores: list[int]
    cases: Counts
    #: the counted messages the turn sent, per destination (ALL: to every other agent), which
    #: the next Tick's ``expect`` must include
    delivered: list[tuple[int, int]] = []


class Offer(Message, tag=True):
    """Planner i → j: my candidate path conflicts with yours; bid once you hold at least the
    trajectory versions of my view (a fleet vector)."""

    to: int
    round: int
    actions: list[int]
    delta_i: int | None
    balance: float
    versions: list[int]
    expect: int = 0  # this tick's orders and outcomes you must have handled before you bid


class Bid(Message, tag=True):
    """j → planner i: what avoiding your path would cost me, and my alternative."""

    to: int
    round: int
    delta_j: int | None
    has_alternative: bool
    alternative: list[int]
    idle: bool
    balance: float


class Decision(Message, tag=True):
    """Planner i → j: the outcome, the version j's alternative gets, and the payment to j."""

    to: int
    round: int
    other_yields: bool
    coin: bool | None
    version: int
    payment: float
    heard: bool = True  # False: the Bid came too late, the planner decided without it


class Restore(Message, tag=True):
    """Planner i → j: my turn failed; take back the route you had before yielding to me."""

    to: int
    version: int
    actions: list[int]


class Levy(Message, tag=True):
    """Planner i → all: pay-to-society, everyone but the yielder pays it a share of Δ."""

    yielder: int
    delta: int
    round: int


class Gone(Message, tag=True):
    """Coordinator → all: an agent stopped for good; its cells are obstacles from now on."""

    agent: int
    cells: list[tuple[int, int]]


class Freeze(Message, tag=True):
    """Coordinator → all: drop your route and hold still; plan again in the next phase."""


class End(Message, tag=True):
    """Coordinator → all: the run is over; report your totals once the messages owed from the
    last tick are in (as for a Tick)."""

    expect: list[int] = []


class Report(Message, tag=True):
    """Agent → coordinator: final counters."""

    astar_calls: int
    balance: float
    wire: Counts = {}  # the agent's transport counters (over Zenoh)


class Finished(Message, tag=True):
    """Coordinator → all: every report is in and the result is written; agents may leave."""


AnyMessage = (Start | Tick | State | Trajectory | Release | Assign | AssignAck | Turn | PlanDone
              | Offer | Bid | Decision | Restore | Levy | Gone | Freeze | End | Report | Finished)


#: One outgoing message and where it goes (an agent id, COORDINATOR or ALL).
Envelope = tuple[int, Message]

#: The messages of a tick that change an agent's state. Their receivers count them, and every
#: Tick, Turn, Offer and End says how many each receiver must have handled first (``expect``):
#: over a network, messages of different senders may overtake each other.
COUNTED: frozenset[type] = frozenset({Release, Assign, Turn, Decision, Restore, Levy, Gone})
