"""The safety sweep: every policy over many seeds, counting violations, starving robots and
robots stuck (no closer to their goal for K ticks) and still stuck at the end.

    python benchmarks/safety_sweep.py                     # 5x5/10 and 10x10/30 x 20 seeds, 15x15/80 x 3
    python benchmarks/safety_sweep.py --seeds 41-80 --scenarios 5,10
    python benchmarks/safety_sweep.py --scenarios 6 --ticks 300 --make-way both   # 8x8/25: 39 % of the cells

The default test run checks 3 seeds per scenario; this is the long version (``pytest -m heavy``
runs the same sweep as tests).
"""

from __future__ import annotations

import argparse
import time

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.karma import MECHANISMS
from karma_dmapf.engine.policies import POLICIES
from karma_dmapf.sim.batch import expand, run_many
from karma_dmapf.sim.scenario import parse_seeds

SCENARIOS = {5: (10, "41-60"), 6: (25, "1-50"), 10: (30, "41-60"), 15: (80, "41-43")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="5,10,15", help="base grid sides: 5, 6 (25 robots), 10 and/or 15")
    ap.add_argument("--seeds", default=None, help="seeds for every scenario (default: 20, and 3 on 15x15)")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--make-way", choices=("off", "on", "both"), default="off",
                    help="the make_way setting (idle robots make way; wider parking): off, on or both")
    args = ap.parse_args()
    unknown = {int(g) for g in args.scenarios.split(",")} - set(SCENARIOS)
    if unknown:
        ap.error(f"unknown scenarios {sorted(unknown)} (choose {', '.join(map(str, SCENARIOS))})")
    bad = 0
    print(f"{'scenario':10} {'policy':17} {'make_way':8} {'runs':>5} {'violations':>10} {'starving':>8} "
          f"{'stuck':>5} {'at end':>6} {'seconds':>8}")
    ways = {"off": (False,), "on": (True,), "both": (False, True)}[args.make_way]
    for grid in (int(g) for g in args.scenarios.split(",")):
        agents, seeds = SCENARIOS[grid]
        # every policy, then every Karma mechanism beyond the paper's (engine/karma.py)
        series = [(p, p, {}) for p in POLICIES] + [(name, "karma", s) for name, s in MECHANISMS.items()]
        for policy, base_policy, settings in series:
            for way in ways:
                t0 = time.perf_counter()
                configs = expand(SimConfig(grid=grid, agents=agents, ticks=args.ticks, make_way=way, **settings),
                                 [base_policy], parse_seeds(args.seeds or seeds))
                results = run_many(configs, jobs=args.jobs, progress=False)
                violations = sum(len(r.violations) for r in results)
                starving = sum(len(r.starving) for r in results)
                stuck = sum(r.stuck_robots for r in results)
                at_end = sum(r.stuck_at_end for r in results)
                bad += violations + starving + at_end
                print(f"{grid}x{grid}/{agents:<4} {policy:17} {'on' if way else 'off':8} {len(results):5d} "
                      f"{violations:10d} {starving:8d} {stuck:5d} {at_end:6d} {time.perf_counter() - t0:8.1f}",
                      flush=True)
    print("all safe" if bad == 0 else f"UNSAFE: {bad} violations, starving robots and robots stuck at the end")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
