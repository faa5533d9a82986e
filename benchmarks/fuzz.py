"""The long fuzz run: mutated messages into every brain from the middle of runs, through the
runtime's own admission (sim/fuzz.py), and corrupted States, acknowledgements and turn reports
into the coordinator. Prints what came of them; exits 1 on any crash or hang.

    python benchmarks/fuzz.py                 # 100 000 per brain
    python benchmarks/fuzz.py --messages 20000 --seed 5
"""

from __future__ import annotations

import argparse
import logging
import time

from karma_dmapf.coordinator.brain import Phase
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.fuzz import fuzz, snapshot


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=100_000, help="per brain")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)  # the faults it provokes are logged as errors: the table counts them
    bad = 0
    print(f"{'world':24} {'brain':22} {'fed':>8} {'admitted':>8} {'gate':>8} {'brain':>7} {'crashes':>7} "
          f"{'hangs':>5} {'slowest ms':>10} {'s':>6}")
    for policy, payment in (("karma", "peer"), ("karma", "society"), ("egoistic", "peer"), ("trip_karma", "peer")):
        cfg = SimConfig(policy=policy, grid=5, agents=6, ticks=60, seed=args.seed, payment=payment)
        cases = [(snapshot(cfg, 20), a, None, f"agent {a}") for a in range(1, 7)]
        for phase, kinds in ((Phase.STATES, ("State",)), (Phase.ACKS, ("AssignAck",)), (Phase.PLANNING, None)):
            cases.append((snapshot(cfg, 20, phase=phase, turns=1), 0, kinds, f"coordinator, {phase.value}"))
        for snap, who, kinds, name in cases:
            t0 = time.perf_counter()
            st = fuzz(snap, who, args.messages, seed=args.seed + who, kinds=kinds)
            bad += len(st.crashes) + len(st.hangs) + (not st.accounted())
            print(f"{policy + '/' + payment:24} {name:22} {st.fed:8d} {st.admitted:8d} {st.turned_away:8d} "
                  f"{st.refused_by_brain:7d} {len(st.crashes):7d} {len(st.hangs):5d} {st.slowest * 1000:10.1f} "
                  f"{time.perf_counter() - t0:6.1f}", flush=True)
            for c in st.crashes[:3] + st.hangs[:3]:
                print("    ", c)
    print("no crash, no hang, every message counted" if bad == 0 else f"FAILED: {bad}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
