"""The planner's side of a negotiation (agent i): its planning turn, Algorithm 1
(:func:`engine.turn.plan_turn`), driven over messages.

The turn is a generator that asks for bids and reports decisions; this side turns each request
into the Offer, Decision, Levy, Restore and PlanDone it means, and each Bid that comes back
into the value the turn waits for. The route the turn commits and the balance its negotiations
leave are the agent's own state: they go through the brain (:class:`Owner`), never around it.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Generator
from typing import Protocol

from karma_dmapf.agent.requests import Requests
from karma_dmapf.agent.wire import from_wire, to_wire
from karma_dmapf.engine import karma
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.engine.turn import SILENT, Ask, Bid, Rules, Settled, TurnOutcome, plan_turn
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, COORDINATOR, COUNTED, Envelope

log = logging.getLogger(__name__)


class Owner(Protocol):
    """What the planner side may ask of the brain, which alone writes the agent's state."""

    @property
    def tick(self) -> int:
        """The tick the agent is in."""

    @property
    def version(self) -> int:
        """The version of the agent's current route."""

    def message(self, cls, **kw) -> m.Message:
        """A message of this agent, numbered in its sequence."""

    def commit(self, actions, version: int | None = None) -> Envelope:
        """Adopt a route from the current pose; its broadcast."""

    def settle(self, balance: float) -> None:
        """Take the balance a negotiation of this agent's turn left it with."""


class PlannerSide:
    """Agent ``me``'s planning turns: one at a time, each until it ends with a PlanDone."""

    def __init__(self, me: int, owner: Owner, view: TrajectoryView, planner: Planner, rules: Rules, streams,
                 requests: Requests, agents: int) -> None:
        self.me = me
        self.owner = owner
        self.requests = requests  # where the PlanDone is kept, as the answer to the Turn
        self.view = view
        self.planner = planner
        self.rules = rules
        self.streams = streams
        self.agents = agents
        self.cases: Counter[str] = Counter()  # negotiations per case, over all turns
        self._turn: Generator | None = None
        self._key: tuple | None = None  # the Turn's request key, for its answer
        self._expect: list[int] = []  # what each agent has been sent this tick before the turn
        self._sent: Counter[int] = Counter()  # counted messages this turn sent, per destination
        self._committed: dict[int, int] = {}  # agent -> the version of its route this turn committed
        self._asking: tuple[int, int] | None = None  # (agent, round) whose Bid the turn awaits

    @property
    def active(self) -> bool:
        """Whether a turn is under way."""
        return self._turn is not None

    @property
    def asking(self) -> tuple[int, int] | None:
        """(agent, round) of the Offer whose Bid the turn is waiting for, if any."""
        return self._asking

    def start(self, msg: m.Turn, goal: int | None, balance: float) -> list[Envelope]:
        """Begin the turn ``msg`` gives, towards ``goal`` with ``balance``; what it sends first."""
        self._key = ("turn", msg.index)
        self._expect = msg.expect
        self._sent = Counter()
        self._committed = {}
        if goal is None or self.view.remaining(self.me):
            return self._finish(TurnOutcome(()))  # nothing to plan: a kept or leftover route
        self._turn = plan_turn(self.view, self.planner, self.streams, self.rules, self.me, goal, msg.tick, balance)
        return self._drive(None)

    def on_bid(self, msg: m.Bid) -> list[Envelope]:
        """Go on with the turn on the partner's Bid."""
        if self._turn is None or self._asking != (msg.sender, msg.round):
            return []  # a Bid that came too late: its negotiation was already settled without it
        self._asking = None
        alternative = tuple(msg.alternative) if msg.has_alternative else None
        return self._drive(Bid(from_wire(msg.delta_j), alternative, msg.idle, msg.balance))

    def timed_out(self) -> list[Envelope]:
        """The agent asked did not answer in time: it is a fixed obstacle for this decision."""
        if self._turn is None or self._asking is None:
            return []
        j, rnd = self._asking
        self._asking = None
        log.warning("agent %d: no bid from agent %d in round %d; treating it as an obstacle", self.me, j, rnd)
        return self._drive(SILENT)

    def _send(self, dest: int, cls, **kw) -> Envelope:
        """A message of this turn, counted for the receivers' ``expect`` when its kind is."""
        if cls in COUNTED:
            self._sent[dest] += 1
        return dest, self.owner.message(cls, **kw)

    def _drive(self, answer: Bid | None) -> list[Envelope]:
        """Run the turn until it needs a Bid or ends; the messages its requests make."""
        out: list[Envelope] = []
        heard = answer is not SILENT  # the decision that follows uses the partner's own bid
        while True:
            try:
                event = self._turn.send(answer)
            except StopIteration as stop:
                self._turn = None
                out.extend(self._finish(stop.value))
                return out
            answer = None
            if type(event) is Ask:
                out.append(self._offer(event))
                self._asking = (event.partner, event.round)
                return out
            out.extend(self._decision(event, heard))

    def _offer(self, ask: Ask) -> Envelope:
        j = ask.partner
        expect = m.entry(self._expect, j) + self._sent[j] + self._sent[ALL]
        return self._send(j, m.Offer, to=j, round=ask.round, actions=list(ask.route), delta_i=to_wire(ask.delta_i),
                          balance=ask.balance, versions=self.view.versions(self.agents), expect=expect)

    def _decision(self, settled: Settled, heard: bool) -> list[Envelope]:
        n = settled.record
        self.owner.settle(settled.balance)
        out = [self._send(n.other, m.Decision, to=n.other, round=n.round, other_yields=n.other_yields, coin=n.coin,
                          version=settled.version, payment=n.payment, heard=heard)]
        if n.other_yields:
            self._committed[n.other] = settled.version
        for t in settled.transfers:
            if isinstance(t, karma.Levy):  # everyone else learns of it from the broadcast
                out.append(self._send(ALL, m.Levy, yielder=t.yielder, delta=t.delta, round=n.round))
        return out

    def _finish(self, outcome: TurnOutcome) -> list[Envelope]:
        owner = self.owner
        out: list[Envelope] = []
        if outcome.route:
            out.append(owner.commit(outcome.route))
            self._committed[self.me] = owner.version
        for j, version, actions in outcome.restored:
            out.append(self._send(j, m.Restore, to=j, version=version, actions=list(actions)))
            self._committed[j] = version
        cases = Counter(n.case() for n in outcome.negotiations) if outcome.negotiations else {}
        if cases:
            self.cases.update(cases)
        done = owner.message(m.PlanDone, agent=self.me, route_len=len(outcome.route),
                             versions=sorted(self._committed.items()),
                             negotiations=outcome.negotiations, restores=[j for j, _, _ in outcome.restored],
                             cases=dict(cases), delivered=sorted(self._sent.items()))
        out.append((COORDINATOR, done))
        self.requests.answered(owner.tick, self._key, [(COORDINATOR, done)])
        return out
