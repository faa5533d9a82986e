"""The safety sweep: every policy over many seeds, counting violations and starving robots.

    python benchmarks/safety_sweep.py                     # 5x5/10 and 10x10/30 x 20 seeds, 15x15/80 x 3
    python benchmarks/safety_sweep.py --seeds 41-80 --scenarios 5,10

The default test run checks 3 seeds per scenario; this is the long version (``pytest -m heavy``
runs the same sweep as tests).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from engine.config import SimConfig  # noqa: E402
from engine.policies import POLICIES  # noqa: E402
from sim.batch import expand, run_many  # noqa: E402
from sim.scenario import parse_seeds  # noqa: E402

SCENARIOS = {5: (10, "41-60"), 10: (30, "41-60"), 15: (80, "41-43")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="5,10,15", help="base grid sides: 5, 10 and/or 15")
    ap.add_argument("--seeds", default=None, help="seeds for every scenario (default: 20, and 3 on 15x15)")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=None)
    args = ap.parse_args()
    bad = 0
    print(f"{'scenario':10} {'policy':13} {'runs':>5} {'violations':>10} {'starving':>8} {'seconds':>8}")
    for grid in (int(g) for g in args.scenarios.split(",")):
        agents, seeds = SCENARIOS[grid]
        for policy in POLICIES:
            t0 = time.perf_counter()
            configs = expand(SimConfig(grid=grid, agents=agents, ticks=args.ticks), [policy],
                             parse_seeds(args.seeds or seeds))
            results = run_many(configs, jobs=args.jobs, progress=False)
            violations = sum(len(r.violations) for r in results)
            starving = sum(len(r.starving) for r in results)
            bad += violations + starving
            print(f"{grid}x{grid}/{agents:<4} {policy:13} {len(results):5d} {violations:10d} {starving:8d} "
                  f"{time.perf_counter() - t0:8.1f}", flush=True)
    print("all safe" if bad == 0 else f"UNSAFE: {bad} violations and starving robots")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
