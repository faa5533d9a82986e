"""The coordinator's requests an agent has seen, and the answers it gave them.

A restarted coordinator runs the interrupted tick again, so a request seen before is answered as
it was then: never executed twice, never counted twice for ``expect``.
"""

from __future__ import annotations

from collections.abc import Callable

from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import Envelope

#: What identifies a coordinator's request within its tick, across the coordinator's restarts.
_KEYS: dict[type, Callable[[m.Message], tuple]] = {
    m.Start: lambda msg: ("start",),
    m.Tick: lambda msg: ("tick",),
    m.Release: lambda msg: ("release", msg.task),
    m.Assign: lambda msg: ("assign", msg.task),
    m.Turn: lambda msg: ("turn", msg.index),
    m.Freeze: lambda msg: ("freeze",),
    m.End: lambda msg: ("end",),
}


class Requests:
    """Per tick, each request's key and the answers given to it (empty while it is worked on)."""

    def __init__(self) -> None:
        self._seen: dict[int, dict[tuple, list[Envelope]]] = {}  # tick -> key -> answers

    @staticmethod
    def key(msg: m.Message) -> tuple | None:
        """What identifies ``msg`` as a request within its tick; None if it is none."""
        request = _KEYS.get(type(msg))
        return None if request is None else request(msg)

    def answers(self, tick: int, key: tuple) -> list[Envelope] | None:
        """The answers given to the request ``key`` of ``tick``; None if it was not seen."""
        return self._seen.setdefault(tick, {}).get(key)

    def taken(self, tick: int, key: tuple) -> None:
        """The request ``key`` of ``tick`` is being worked on: a repeat gets nothing yet."""
        self._seen.setdefault(tick, {})[key] = []

    def answered(self, tick: int, key: tuple, out: list[Envelope]) -> list[Envelope]:
        """Remember ``out`` as the answer to the request ``key`` of ``tick``; returns it."""
        self._seen.setdefault(tick, {})[key] = list(out)
        return out

    def forget_before(self, tick: int) -> None:
        """Forget requests of ticks before ``tick`` (a resumed run goes back one tick at most)."""
        if len(self._seen) > 2:
            for old in [k for k in self._seen if k < tick]:
                del self._seen[old]
