"""The coordinator's outgoing messages: numbered, stamped with the run and the tick, and counted
for the ``expect`` of the next Tick (or End) their receivers get.

Every room of the coordinator sends through the one :class:`Outbox`, so that the numbering and
the counts agree whoever wrote the message.
"""

from __future__ import annotations

from karma_dmapf.coordinator.state import CoordinatorState
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, COORDINATOR, COUNTED, Envelope


class _Mirror:
    """A fleet vector kept beside one of the state's per-agent books (agent -> n), so that a
    Turn copies one list instead of sorting n pairs; built anew whenever the state holds a new
    dict (a new tick's count, a resumed checkpoint)."""

    def __init__(self, agents: int) -> None:
        self.agents = agents
        self.books: dict[int, int] | None = None
        self.vector: list[int] = []

    def of(self, books: dict[int, int]) -> list[int]:
        """The vector of ``books`` (read only: copy it into a message)."""
        if self.books is not books:
            vector = [0] * self.agents
            for a, n in books.items():
                if 1 <= a <= self.agents:
                    vector[a - 1] = n
            self.books, self.vector = books, vector
        return self.vector

    def set(self, books: dict[int, int], a: int, n: int) -> None:
        """``books[a] = n``, in the vector too."""
        books[a] = n
        if 1 <= a <= self.agents:
            self.of(books)[a - 1] = n


class Outbox:
    """Makes the coordinator's messages and keeps the counts the agents must have received."""

    def __init__(self, run: str, agents: int, state: CoordinatorState) -> None:
        self.run = run
        self.state = state
        self.seq = 0
        self._versions, self._owed = _Mirror(agents), _Mirror(agents)  # of state.versions, state.owed

    def msg(self, cls, **kw) -> m.Message:
        """A message of the coordinator, numbered next."""
        self.seq += 1
        return cls(run=self.run, tick=self.state.tick, sender=COORDINATOR, seq=self.seq, **kw)

    def send(self, dest: int, cls, **kw) -> Envelope:
        """A message, counted for the next ``expect`` of its receiver when its kind is counted."""
        if cls in COUNTED:
            self.owe(dest, 1)
        return dest, self.msg(cls, **kw)

    def owe(self, dest: int, n: int, sender: int = COORDINATOR) -> None:
        """Count ``n`` messages that ``dest`` (everyone live but ``sender``, for ALL) must receive."""
        owed = self.state.owed
        for a in (sorted(a for a in self.state.live if a != sender) if dest == ALL else (dest,)):
            self._owed.set(owed, a, owed.get(a, 0) + n)

    def take_owed(self) -> list[int]:
        """What each agent must have received before the next Tick or End (a fleet vector); a new count."""
        expect = self._owed.of(self.state.owed).copy() if self.state.owed else []
        self.state.owed = {}
        return expect

    def book_version(self, agent: int, version: int) -> None:
        """The newest trajectory version of ``agent`` known to exist (the next Turns require it)."""
        if version > self.state.versions.get(agent, 0):
            self._versions.set(self.state.versions, agent, version)

    def turn(self, agent: int, index: int) -> Envelope:
        """The Turn of ``agent``: counted for it too, with the versions and counts it must hold."""
        self.owe(agent, 1)
        return agent, self.msg(m.Turn, agent=agent, index=index,
                               versions=self._versions.of(self.state.versions).copy(),
                               expect=self._owed.of(self.state.owed).copy())
