"""Messages an agent cannot handle yet. Over a network nothing orders messages of different
senders: a Turn or an Offer may come before the routes it was planned against, and an order of
the coordinator before the messages of others it counts on (its ``expect``)."""

from __future__ import annotations

from collections import Counter

from karma_dmapf.agent.others import Others
from karma_dmapf.protocol import messages as m


class WaitingRoom:
    """Agent ``me``'s held messages, and per tick the counted messages it has received."""

    def __init__(self, me: int, others: Others) -> None:
        self.me = me
        self.others = others
        self.held: list[m.Message] = []  # in the order they came
        self._got: Counter[int] = Counter()

    def count(self, msg: m.Message) -> None:
        """One more counted message of ``msg``'s tick has come."""
        self._got[msg.tick] += 1

    def ready(self, msg: m.Message) -> bool:
        """Whether everything ``msg`` needs has come."""
        kind = type(msg)
        if kind is m.Turn:
            return not self.others.missing(msg.versions) and self._got[msg.tick] >= self._owed(msg)
        if kind is m.Offer:
            return not self.others.missing(msg.versions) and self._got[msg.tick] >= msg.expect
        if kind is m.Tick:
            return self._got[msg.tick - 1] >= self._owed(msg)
        if kind is m.End:
            return self._got[msg.tick] >= self._owed(msg)
        if kind is m.Release:  # a task cancelled by a robot that stopped: once its Gone is here
            return msg.stopped == 0 or msg.stopped in self.others.view.ghosts
        return True

    def _owed(self, msg: m.Tick | m.End | m.Turn) -> int:
        return m.entry(msg.expect, self.me)

    def hold(self, msg: m.Message) -> None:
        """Keep ``msg`` until it is ready."""
        self.held.append(msg)

    def next_ready(self) -> m.Message | None:
        """The first held message that is ready now, taken out; None if there is none."""
        # from the first each time: handling one may make or break the readiness of others
        for msg in self.held:
            if self.ready(msg):
                self.held.remove(msg)
                return msg
        return None

    def wanted(self) -> list[int]:
        """Agents whose newer trajectory a held Turn or Offer needs."""
        out: set[int] = set()
        for msg in self.held:
            if type(msg) is m.Turn or type(msg) is m.Offer:
                out.update(self.others.missing(msg.versions))
        return sorted(out)
