"""What every decoded message is checked against before a brain sees it (DESIGN.md "Trust").

:func:`problem` knows the world (how many agents, how large the floor, how deep the table,
how long the run) and nothing of any brain's state: sender ids in range and allowed to send
that kind, on the channel that kind travels on, ticks and sequence numbers plausible, cells on
the grid, headings and actions valid, routes no longer than the reservation table, numbers
finite and in range, lists bounded. What needs a brain's state (is this my task, did I bid in
this round, is this the pose your route puts you in) the brains check themselves.

:class:`Refusals` counts what was turned away, by kind, sender and reason, and logs each
(sender, kind, reason) once.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.traffic.right_of_way import REACH
from karma_dmapf.engine.types import ACTION_CODES
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, COORDINATOR

log = logging.getLogger(__name__)

#: What each role sends on each channel of its prefix (:func:`protocol.keys.channel_of`), as the
#: code sends it: the coordinator's brain, outbox, desk and fault handling, the agents' brain and
#: planner and partner sides, and the two queryables that answer with a message. The gate decodes
#: a message with only its key's kinds, so that a kind its sender's role never sends there is
#: refused before it is built. A channel of no entry carries no message at all: the coordinator's
#: ``events`` and ``history`` carry event records, every ``alive`` a liveliness token, a ``to`` the
#: coordinator or an agent to itself nothing, and a viewer writes nothing anywhere.
SENDS: dict[tuple[str, str], frozenset[type]] = {
    ("coordinator", "all"): frozenset({m.Start, m.Tick, m.Gone, m.Freeze, m.End, m.Finished}),
    ("coordinator", "to/agent"): frozenset({m.Release, m.Assign, m.Turn}),
    ("coordinator", "start"): frozenset({m.Start}),
    ("agent", "all"): frozenset({m.Trajectory, m.Levy}),
    ("agent", "to/coordinator"): frozenset({m.State, m.AssignAck, m.PlanDone, m.Report}),
    ("agent", "to/agent"): frozenset({m.Offer, m.Bid, m.Decision, m.Restore}),
    ("agent", "traj"): frozenset({m.Trajectory}),
}


def role(sender: int) -> str:
    """The role of a process id: ``coordinator`` or ``agent`` (a viewer has no id that writes)."""
    return "coordinator" if sender == COORDINATOR else "agent"


def _sent_by(who: str) -> frozenset[type]:
    return frozenset().union(*(kinds for (r, _), kinds in SENDS.items() if r == who))


#: What each role may send, anywhere.
COORDINATOR_SENDS = _sent_by("coordinator")
AGENT_SENDS = _sent_by("agent")
#: The kinds that are broadcast (all others go to one receiver).
BROADCAST = SENDS[("coordinator", "all")] | SENDS[("agent", "all")]
#: The kinds that name their one receiver in a ``to`` field.
ADDRESSED = frozenset({m.Offer, m.Bid, m.Decision, m.Restore})
_BIG = 2 ** 31


@dataclass(frozen=True, slots=True)
class World:
    """The dimensions every message must fit."""

    agents: int
    width: int
    height: int
    depth: int
    ticks: int
    rounds: int  # the most negotiation rounds of one turn
    delta: int  # the largest cost to change (a route is at most ``depth`` actions long)
    balance: float  # the largest balance magnitude a message may carry
    codes: frozenset = frozenset({0, 1, 2, 3})  # the action codes of the run's action model

    @classmethod
    def of(cls, config: SimConfig) -> World:
        """The world of a run."""
        floor = config.world_map
        bound = max(abs(config.min_balance), abs(config.max_balance or 0), abs(config.initial_karma)) + 1e6
        return cls(config.agents, floor.width, floor.height, config.depth, config.ticks,
                   max(10, 2 * config.agents), config.depth + 4 * floor.width * floor.height, bound,
                   ACTION_CODES[config.actions])


class Refusals:
    """Messages turned away: counted by kind, sender and reason; each case logged once."""

    def __init__(self, who: str) -> None:
        self.who = who
        self.counts: Counter[str] = Counter()
        self._told: set[tuple[int, str, str]] = set()

    def refuse(self, kind: str, sender: int, reason: str, detail: str = "") -> None:
        """Count one message turned away (``reason``: a short word; ``detail``: for the log)."""
        self.counts[f"{kind} from {sender}: {reason}"] += 1
        if (sender, kind, reason) not in self._told:
            self._told.add((sender, kind, reason))
            log.warning("%s: refused a %s from %d (%s)%s", self.who, kind, sender, reason,
                        f": {detail}" if detail else "")

    def total(self) -> int:
        """How many messages were turned away."""
        return sum(self.counts.values())


def problem(msg: m.Message, world: World | None, receiver: int | None, broadcast: bool | None = None
            ) -> tuple[str, str] | None:
    """(reason, detail) if ``msg`` does not fit the world, else None. ``receiver``: the process
    the key it came on addresses (None: a broadcast or a query's answer); ``broadcast``: whether
    it came on a broadcast key (None: not known, for a query's answer)."""
    kind = type(msg)
    sender = msg.sender
    if sender == COORDINATOR:
        if kind not in COORDINATOR_SENDS:
            return "kind", f"the coordinator does not send {kind.__name__}"
    elif kind not in AGENT_SENDS:
        return "kind", f"an agent does not send {kind.__name__}"
    if broadcast is not None and broadcast != (kind in BROADCAST):
        return "channel", f"{kind.__name__} came on a {'broadcast' if broadcast else 'direct'} key"
    if not (0 <= msg.seq < 2 ** 62) or not (0 <= msg.tick < _BIG):
        return "header", f"tick {msg.tick}, sequence {msg.seq}"
    if kind in ADDRESSED and ((receiver is not None and msg.to != receiver) or msg.to == sender):
        return "address", f"addressed to {msg.to}"
    if world is None:
        return None  # the run is not known yet: the rest is checked once it is
    if sender != COORDINATOR and not 1 <= sender <= world.agents:
        return "sender", f"agent {sender} is not in the run"
    if msg.tick > world.ticks + 1:
        return "tick", f"tick {msg.tick} of a run of {world.ticks}"
    detail = _FIELDS[kind](msg, world)
    return None if detail is None else ("field", detail)


# ---------------------------------------------------------------------- field checks
def _agent(w: World, a) -> str | None:
    return None if 1 <= a <= w.agents else f"agent {a} is not in the run"


def _cell(w: World, x, y) -> str | None:
    return None if 0 <= x < w.width and 0 <= y < w.height else f"cell {(x, y)} is off the {w.width}x{w.height} grid"


def _heading(h) -> str | None:
    return None if h in (0, 1, 2, 3) else f"heading {h}"


def _actions(w: World, actions) -> str | None:
    if len(actions) > w.depth:
        return f"a route of {len(actions)} actions (the table is {w.depth} deep)"
    codes = w.codes
    return None if all(a in codes for a in actions) else \
        f"an action that is not one of {', '.join(map(str, sorted(codes)))}"


def _count(v, top: int, what: str) -> str | None:
    return None if 0 <= v <= top else f"{what} {v}"


def _number(v, top: float, what: str) -> str | None:
    return None if math.isfinite(v) and abs(v) <= top else f"{what} {v}"


def _delta(w: World, d, what: str) -> str | None:
    return None if d is None or abs(d) <= w.delta else f"{what} {d}"


def _pairs(w: World, pairs, top: int, what: str) -> str | None:
    if len(pairs) > w.agents + 1:
        return f"{len(pairs)} {what} entries"
    for a, n in pairs:
        if not (a == ALL or 1 <= a <= w.agents) or not 0 <= n <= top:
            return f"{what} entry {(a, n)}"
    return None


def _vector(w: World, vector, top: int, what: str) -> str | None:
    if not vector:
        return None  # all zero
    if len(vector) != w.agents:
        return f"{len(vector)} {what} entries for {w.agents} agents"
    low, high = min(vector), max(vector)  # in C: a Turn of 1 000 robots without a Python loop
    return None if 0 <= low and high <= top else f"{what} {low if low < 0 else high}"


def _expect(w: World, vector) -> str | None:
    return _vector(w, vector, 4 * w.agents * w.rounds + 16, "expect")


def _versions(w: World, vector) -> str | None:
    return _vector(w, vector, _BIG, "version")


def _first(*checks) -> str | None:
    return next((c for c in checks if c is not None), None)


def _start(msg: m.Start, w: World) -> str | None:
    if msg.tick != 0:
        return f"a Start at tick {msg.tick}"
    if len(msg.poses) != w.agents or sorted(p.agent for p in msg.poses) != list(range(1, w.agents + 1)):
        return "the poses do not name every agent once"
    return _first(*(_first(_cell(w, p.x, p.y), _heading(p.heading)) for p in msg.poses))


def _state(msg: m.State, w: World) -> str | None:
    return _first(_cell(w, msg.x, msg.y), _heading(msg.heading), _count(msg.status, 2, "status"),
                  None if msg.task is None or msg.task >= 1 else f"task {msg.task}",
                  _count(msg.remaining, w.depth, "remaining actions"), _number(msg.balance, w.balance, "balance"),
                  _count(msg.version, _BIG, "version"), _count(msg.min_task, 4 * w.width * w.height, "min task time"),
                  None if msg.picked is None or msg.picked >= 1 else f"picked task {msg.picked}",
                  _count(msg.astar_calls, _BIG, "A* calls"))


def _trajectory(msg: m.Trajectory, w: World) -> str | None:
    return _first(None if msg.agent == msg.sender else f"the trajectory of agent {msg.agent}",
                  _count(msg.version, _BIG, "version"), _count(msg.t0, w.ticks + 1, "start tick"),
                  _cell(w, msg.x, msg.y), _heading(msg.heading), _actions(w, msg.actions))


def _assign(msg: m.Assign, w: World) -> str | None:
    return _first(_agent(w, msg.agent), None if msg.task >= 1 else f"task {msg.task}",
                  _cell(w, msg.pickup_x, msg.pickup_y), _cell(w, msg.delivery_x, msg.delivery_y))


def _ack(msg: m.AssignAck, w: World) -> str | None:
    top = 4 * w.width * w.height
    return _first(None if msg.task >= 1 else f"task {msg.task}", _count(msg.status, 2, "status"),
                  _count(msg.min_pickup, top, "min pickup time"), _count(msg.min_task, top, "min task time"))


def _turn(msg: m.Turn, w: World) -> str | None:
    return _first(_agent(w, msg.agent), _count(msg.index, w.agents, "turn index"), _versions(w, msg.versions),
                  _expect(w, msg.expect))


def _negotiation(w: World, n, planner: int) -> str | None:
    return _first(None if n.planner == planner else f"a negotiation of planner {n.planner}", _agent(w, n.other),
                  _count(n.round, w.rounds, "round"), _delta(w, n.delta_i, "Δi"), _delta(w, n.delta_j, "Δj"),
                  _number(n.payment, w.delta, "payment"))


def _plan_done(msg: m.PlanDone, w: World) -> str | None:
    if (len(msg.negotiations) > w.rounds or len(msg.restores) > w.agents or len(msg.cases) > 16
            or len(msg.versions) > w.agents):
        return "too many negotiations, restores, cases or versions"
    return _first(None if msg.agent == msg.sender else f"the turn of agent {msg.agent}",
                  _count(msg.route_len, w.depth, "route length"),
                  *(_first(_agent(w, a), _count(v, _BIG, "version")) for a, v in msg.versions),
                  *(_negotiation(w, n, msg.sender) for n in msg.negotiations),
                  *(_agent(w, a) for a in msg.restores),
                  *(_count(v, w.rounds, "case count") for v in msg.cases.values()),
                  _pairs(w, msg.delivered, 4 * w.agents * w.rounds, "delivered"))


def _offer(msg: m.Offer, w: World) -> str | None:
    return _first(_agent(w, msg.to), _count(msg.round, w.rounds, "round"), _actions(w, msg.actions),
                  _delta(w, msg.delta_i, "Δi"), _number(msg.balance, w.balance, "balance"), _versions(w, msg.versions),
                  _count(msg.expect, 4 * w.agents * w.rounds + 16, "expect"))


def _bid(msg: m.Bid, w: World) -> str | None:
    return _first(_agent(w, msg.to), _count(msg.round, w.rounds, "round"), _delta(w, msg.delta_j, "Δj"),
                  _actions(w, msg.alternative), _number(msg.balance, w.balance, "balance"))


def _decision(msg: m.Decision, w: World) -> str | None:
    return _first(_agent(w, msg.to), _count(msg.round, w.rounds, "round"), _count(msg.version, _BIG, "version"),
                  _number(msg.payment, w.delta, "payment"))


def _levy(msg: m.Levy, w: World) -> str | None:
    return _first(_agent(w, msg.yielder), _delta(w, msg.delta, "Δ"), _count(msg.round, w.rounds, "round"))


def _tick(msg: m.Tick, w: World) -> str | None:
    if len(msg.claims) > w.agents or len({c.agent for c in msg.claims}) != len(msg.claims):
        return f"{len(msg.claims)} claims for {len({c.agent for c in msg.claims})} agents"
    for c in msg.claims:
        if not 1 <= len(c.cells) <= REACH:
            return f"a claim of {len(c.cells)} cells"
    cells = [tuple(xy) for c in msg.claims for xy in c.cells]
    if len(set(cells)) != len(cells):
        return "a cell claimed twice"  # a view keeps one claimant per cell
    return _first(_expect(w, msg.expect), *(_agent(w, c.agent) for c in msg.claims),
                  *(_cell(w, x, y) for c in msg.claims for x, y in c.cells))


def _gone(msg: m.Gone, w: World) -> str | None:
    if not 1 <= len(msg.cells) <= 2:
        return f"{len(msg.cells)} blocked cells"
    return _first(_agent(w, msg.agent), *(_cell(w, x, y) for x, y in msg.cells))


def _report(msg: m.Report, w: World) -> str | None:
    if len(msg.wire) > 256:
        return f"{len(msg.wire)} transport counters"
    return _first(_count(msg.astar_calls, _BIG, "A* calls"), _number(msg.balance, w.balance, "balance"),
                  *(_count(v, 2 ** 62, "counter") for v in msg.wire.values()))


_FIELDS = {
    m.Start: _start,
    m.Tick: _tick,
    m.State: _state,
    m.Trajectory: _trajectory,
    m.Release: lambda msg, w: _first(_agent(w, msg.agent), None if msg.task >= 1 else f"task {msg.task}",
                                     _count(msg.delay, w.ticks + w.depth, "delay"),
                                     None if msg.stopped == 0 else _agent(w, msg.stopped)),
    m.Assign: _assign,
    m.AssignAck: _ack,
    m.Turn: _turn,
    m.PlanDone: _plan_done,
    m.Offer: _offer,
    m.Bid: _bid,
    m.Decision: _decision,
    m.Restore: lambda msg, w: _first(_agent(w, msg.to), _count(msg.version, _BIG, "version"), _actions(w, msg.actions)),
    m.Levy: _levy,
    m.Gone: _gone,
    m.Freeze: lambda msg, w: None,
    m.End: lambda msg, w: _expect(w, msg.expect),
    m.Report: _report,
    m.Finished: lambda msg, w: None,
}
