"""The planning phase of a tick (DESIGN.md "One tick, in phases", step 4): the planners take
their turns one at a time, in an order drawn afresh each tick from the run's seed (token
passing keeps id order), and each finished turn tells what it committed.

The coordinator never plans and never decides a negotiation: it hands out the Turns and books
the versions, the negotiation records and the message counts a turn reports.
"""

from __future__ import annotations

from karma_dmapf.coordinator.outbox import Outbox
from karma_dmapf.coordinator.state import CoordinatorState, TickScratch
from karma_dmapf.engine.types import Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import Envelope


class PlanningTurns:
    """The turn order of the tick under way and what its turns committed."""

    def __init__(self, negotiates: bool, streams, state: CoordinatorState, this_tick: TickScratch,
                 outbox: Outbox) -> None:
        self.negotiates, self.streams = negotiates, streams
        self.state, self.this_tick, self.outbox = state, this_tick, outbox

    def begin(self) -> None:
        """The tick's planners (a task, no route left), in a fresh seeded order (id order: token passing)."""
        state = self.state
        planners = [a for a in sorted(state.live) if state.status[a] != Status.IDLE and state.states[a].remaining == 0]
        if self.negotiates and len(planners) > 1:
            self.streams.planning_order(state.tick).shuffle(planners)
        self.this_tick.order, self.this_tick.turn = planners, 0

    def planner(self) -> int | None:
        """The agent whose turn was handed out last, if any."""
        this_tick = self.this_tick
        return this_tick.order[this_tick.turn - 1] if 0 < this_tick.turn <= len(this_tick.order) else None

    def upcoming(self) -> int | None:
        """The planner whose turn :meth:`next` would hand out, if any."""
        this_tick = self.this_tick
        return next((a for a in this_tick.order[this_tick.turn:] if a in self.state.live), None)

    def next(self) -> Envelope | None:
        """The next planner's Turn (a planner that stopped loses its turn), or None after the last."""
        this_tick = self.this_tick
        while this_tick.turn < len(this_tick.order) and this_tick.order[this_tick.turn] not in self.state.live:
            this_tick.turn += 1
        if this_tick.turn >= len(this_tick.order):
            return None
        this_tick.turn += 1
        return self.outbox.turn(this_tick.order[this_tick.turn - 1], this_tick.turn - 1)

    def book(self, msg: m.PlanDone, delivered) -> list[int]:
        """Book a finished turn (``delivered``: what it really sent); the agents it names but did not commit."""
        state, this_tick = self.state, self.this_tick
        # the routes the turn committed: the planner's own, its partners' who gave way, the ones it
        # restored; a version of anyone else is a lie that would hold every later Turn up
        could = {msg.sender, *msg.restores, *(n.other for n in msg.negotiations if n.other_yields)}
        refused = []
        for a, v in msg.versions:
            if a in could and a in state.status:
                self.outbox.book_version(a, v)
            else:
                refused.append(a)
        this_tick.negotiations.extend(msg.negotiations)
        this_tick.restores.extend((msg.sender, j) for j in msg.restores)
        for dest, n in delivered:  # the turn's orders and outcomes the next Tick must wait for
            self.outbox.owe(dest, n, sender=msg.sender)
        for case, n in msg.cases.items():
            state.cases[case] = state.cases.get(case, 0) + n
        return refused
