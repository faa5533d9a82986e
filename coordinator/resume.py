"""Checkpoint and resume (DESIGN.md "Faults": a restarted coordinator resumes the run from the
journal and nothing delivered is lost).

While the run goes on, each finished tick leaves a journal entry: its event record, the tasks
delivered and lost in it, and a checkpoint of the state the next tick starts from. A successor
rebuilds the books and the state from the entries, sends the last tick's orders again, takes
the routes committed while no coordinator listened, and runs the unfinished tick again.
"""

from __future__ import annotations

from dataclasses import replace

import msgspec

from karma_dmapf.coordinator.audit import Auditor
from karma_dmapf.coordinator.journal import EPOCH_SEQ, Entry
from karma_dmapf.coordinator.outbox import Outbox
from karma_dmapf.coordinator.state import CoordinatorState, RunBooks, TickScratch
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import Envelope


class Recovery:
    """The journal entries a running coordinator leaves, and what a resumed one takes from them."""

    def __init__(self, config: SimConfig, state: CoordinatorState, this_tick: TickScratch, books: RunBooks,
                 outbox: Outbox, auditor: Auditor | None) -> None:
        self.config, self.state, self.this_tick, self.books, self.outbox = config, state, this_tick, books, outbox
        self.auditor = auditor
        #: journaling (the process runtime): each finished tick's entry waits in ``entries`` to be written
        self.journaling = False
        self.entries: list[Entry] = []
        self._resend: list[Envelope] = []  # the journal's last orders, for a resumed tick to send again
        self._deferred: list[m.Trajectory] = []  # routes a resumed, auditing coordinator takes after its first states

    # ------------------------------------------------------------------ while the run goes on
    def keep(self) -> None:
        """Journal the tick just finished (when journaling), with the state the next tick starts from."""
        if self.journaling:
            this_tick = self.this_tick
            self.entries.append(Entry(self.books.records[-1], [replace(t) for t in this_tick.delivered],
                                      [replace(t) for t in this_tick.lost], self.state.copy()))

    def take_entries(self, out: list[Envelope]) -> list[Entry]:
        """The entries finished since the last call, to write before ``out`` is sent."""
        # the last one keeps the orders of ``out`` before its next Tick (or End): a successor resends them
        entries, self.entries = self.entries, []
        k = next((i for i, (_, msg) in enumerate(out) if type(msg) in (m.Tick, m.End)), len(out))
        if entries and k:
            entries[-1] = msgspec.structs.replace(entries[-1], resend=list(out[:k]))
        return entries

    # ------------------------------------------------------------------ a successor
    def restore(self, entries: list[Entry], epoch: int) -> bool:
        """Take the books and state the entries leave (messages from a fresh epoch); whether a tick was done."""
        books = self.books
        self.outbox.seq = epoch * EPOCH_SEQ
        if not entries:
            return False
        for e in entries:
            books.records.append(e.record)
            books.violations.extend(e.record.violations)
            for task in e.delivered:
                books.completed.setdefault(task.agent, []).append(task)
                books.by_id[task.id] = task
            for task in e.lost:
                books.lost.append(task)
                books.by_id[task.id] = task
        c = entries[-1].checkpoint
        known = set(range(1, self.config.agents + 1))
        if (c.tick != len(entries) or c.tick > self.config.ticks or not set(c.live) <= known
                or not set(c.status) <= known or not set(c.states) <= known):
            raise ValueError(f"the journal's checkpoint of tick {c.tick} does not fit its run "
                             f"({self.config.agents} agents, {self.config.ticks} ticks)")
        self.state.take(c)
        if self.auditor is not None:
            self.auditor.ledger = self.state.ledger
        books.by_id.update((task.id, task) for task in self.state.tasks)
        self._resend = list(entries[-1].resend)
        return True

    def resent(self) -> list[Envelope]:
        """The journal's last orders again, numbered anew (agents tell a repeat from its key, not its number)."""
        again = []
        for dest, msg in self._resend:
            self.outbox.seq += 1
            again.append((dest, msgspec.structs.replace(msg, seq=self.outbox.seq)))
        return again

    def defer(self, trajectories) -> None:
        """Hold routes back until the states of the tick run again are checked."""
        # those states answer the routes of the journal's checkpoint, not these
        self._deferred = list(trajectories)

    def adopt_deferred(self) -> None:
        """Take the routes held back by :meth:`defer`, if any."""
        if self._deferred:
            adopted, self._deferred = self._deferred, []
            self.adopt(adopted)

    def adopt(self, trajectories) -> None:
        """Take the newest committed route of each live agent among ``trajectories``."""
        state = self.state
        for msg in trajectories:
            known = state.trajectories.get(msg.agent)
            if type(msg) is m.Trajectory and msg.agent in state.live and (known is None or msg.version > known.version):
                state.trajectories[msg.agent] = msg
                self.outbox.book_version(msg.agent, msg.version)
