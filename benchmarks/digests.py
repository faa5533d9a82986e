"""Digests of fixed runs: a refactor that changes one of them changed a result.

Each row runs one configuration in the simulator (the in-memory bus through the wire codec for
some) and prints a short SHA-256 of its metrics, final balances, negotiation cases and the whole
per-tick event record. Compare the output before and after a change:

    python benchmarks/digests.py > before.txt      # on the old tree
    python benchmarks/digests.py --check before.txt  # on the new one: exit 1 on any difference
    python benchmarks/digests.py --quick           # the paper's worlds only (seconds)
"""

from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path

import msgspec

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.run import simulate

# the paper's profile under every map row: what a row runs is what it names, whatever a map's profile says
WAREHOUSE = dict(map="warehouse-10-20-10-2-1", lanes="one-way", planning_horizon=10, make_way=True,
                 strict_swaps=True, profile="paper")
KIVA = dict(map="kiva", make_way=True, strict_swaps=True, profile="paper")

#: (name, settings, simulate's keywords, quick): every setting explicit, so that map profiles or
#: new defaults cannot move a row
ROWS = [
    ("karma30", dict(policy="karma", grid=10, agents=30, ticks=100, seed=41), {}, True),
    ("karma30-wire", dict(policy="karma", grid=10, agents=30, ticks=100, seed=42), dict(wire=True), True),
    ("egoistic25", dict(policy="egoistic", grid=8, agents=25, ticks=150, seed=3, make_way=True), {}, True),
    ("tp20", dict(policy="token_passing", grid=10, agents=20, ticks=100, seed=7), {}, True),
    ("utilitarian10-v1", dict(policy="utilitarian", grid=5, agents=10, ticks=200, seed=44, step_order="v1"),
     {}, True),
    ("tripkarma-delay", dict(policy="trip_karma", grid=5, agents=10, ticks=200, seed=45, loop="delay"), {},
     True),
    ("credit", dict(policy="karma", grid=10, agents=30, ticks=100, seed=43, payment="none", delay_credit=1.0),
     {}, True),
    ("ref-karma10", dict(policy="karma", grid=5, agents=10, ticks=100, seed=41, streams="reference"), {}, True),
    ("ref-ego30", dict(policy="egoistic", grid=10, agents=30, ticks=100, seed=42, streams="reference"), {},
     True),
    ("stop-audit", dict(policy="karma", grid=5, agents=10, ticks=100, seed=42), dict(stops={29: [2]}, audit=True),
     True),
    ("stops", dict(policy="egoistic", grid=10, agents=30, ticks=100, seed=5), dict(stops={10: [3], 40: [7, 8]}),
     True),
    ("kiva100", dict(policy="karma", agents=100, ticks=120, seed=1, **KIVA), {}, False),
    ("kivaLL", dict(policy="karma", agents=192, ticks=80, seed=1, tasks="lifelong", actions="4-connected", **KIVA),
     {}, False),
    ("wh300", dict(policy="karma", agents=300, ticks=80, seed=1, shelf_cap=400, right_of_way=50, **WAREHOUSE),
     {}, False),
    ("wh300tp", dict(policy="token_passing", agents=300, ticks=60, seed=2, right_of_way=20, **WAREHOUSE), {},
     False),
]


def digest(result) -> str:
    """A short digest of what a run computed (never its wall time)."""
    enc = msgspec.json.Encoder()
    h = hashlib.sha256()
    h.update(enc.encode(sorted((k, repr(v)) for k, v in result.metrics.items())))
    h.update(enc.encode([float(b) for b in result.karma_balances]))
    h.update(enc.encode(sorted(result.negotiation_cases.items())))
    h.update(enc.encode(result.records))
    return h.hexdigest()[:12]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the paper's square worlds")
    ap.add_argument("--check", metavar="FILE", help="compare with an earlier output; exit 1 on a difference")
    args = ap.parse_args()
    want = {}
    if args.check:
        for line in Path(args.check).read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2:
                want[parts[0]] = parts[1]
    bad = 0
    for name, settings, how, quick in ROWS:
        if args.quick and not quick:
            continue
        t0 = time.perf_counter()
        result = simulate(SimConfig(**settings), **how)
        d = digest(result)
        note = ""
        if name in want and want[name] != d:
            note, bad = f"  DIFFERS (was {want[name]})", bad + 1
        print(f"{name} {d} {result.metrics['Completed Tasks']} tasks {time.perf_counter() - t0:.1f}s{note}",
              flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
