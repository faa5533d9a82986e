"""Δ on the wire. The engine's INF (``sys.maxsize``) is a detail of this implementation: a
message says "cannot change its route" with no Δ at all (``int | None`` in protocol/messages.py)."""

from __future__ import annotations

from karma_dmapf.engine.types import INF


def to_wire(delta: int) -> int | None:
    """A Δ as a message carries it."""
    return None if delta == INF else delta


def from_wire(delta: int | None) -> int:
    """A Δ as the engine reckons with it."""
    return INF if delta is None else delta
