"""The conformance kit: two runs that should be the same, compared field by field.

Used for determinism (same seed twice, other hash seeds, the wire codec in between) and for
simulator-versus-processes equality.
"""

from __future__ import annotations

import math

import msgspec

from karma_dmapf.engine.results import RunResult


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def differences(a: RunResult, b: RunResult, limit: int = 10) -> list[str]:
    """What differs between two runs: metrics, balances, cases, violations, event records."""
    out = []
    for k in a.metrics:
        if not _same(a.metrics[k], b.metrics.get(k)):
            out.append(f"metric {k}: {a.metrics[k]!r} != {b.metrics.get(k)!r}")
    if list(map(float, a.karma_balances)) != list(map(float, b.karma_balances)):
        out.append(f"karma balances: {a.karma_balances} != {b.karma_balances}")
    if a.negotiation_cases != b.negotiation_cases:
        out.append("negotiation cases differ")
    if len(a.records) != len(b.records):
        out.append(f"{len(a.records)} tick records != {len(b.records)}")
    enc = msgspec.json.Encoder()
    for ra, rb in zip(a.records, b.records):
        if enc.encode(ra) != enc.encode(rb):
            out.append(f"event record of tick {ra.tick} differs")
            if len(out) >= limit:
                break
    return out
