"""Default mode vs reference mode: is the fast, keyed-stream simulator the same model?

Runs both modes over many seeds per policy and scenario and compares the per-run metrics with
Welch's two-sample t-test and the Mann-Whitney U test at the 1 % level. Prints one line per
(scenario, policy, metric) and a verdict with Holm's correction for the many tests.

    python benchmarks/parity.py                 # 5x5/10 and 10x10/30, T = 100, 20 seeds
    python benchmarks/parity.py --seeds 30 --grids 5
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from scipy import stats

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.batch import expand, run_many

SCENARIOS = {5: 10, 10: 30, 15: 80}
METRICS = ("Completed Tasks", "A* Calls", "Avg Task Time (incl. Reallocation) (all agents)",
           "Avg Service Time (all agents)", "Avg Task Delay (all agents)", "Std Cumulative Delay (per agent)")
POLICIES = ("token_passing", "egoistic", "utilitarian", "karma", "trip_karma")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds per policy and mode (from 1000 on)")
    ap.add_argument("--grids", default="5,10", help="base grid sizes, comma separated (5, 10, 15)")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--alpha", type=float, default=0.01)
    ap.add_argument("--jobs", type=int, default=None)
    args = ap.parse_args()
    seeds = range(1000, 1000 + args.seeds)
    policies = args.policies.split(",")
    tests = []
    t0 = time.perf_counter()
    for grid in (int(g) for g in args.grids.split(",")):
        base = SimConfig(grid=grid, agents=SCENARIOS[grid], ticks=args.ticks)
        runs = {}
        for mode in ("keyed", "reference"):
            configs = expand(replace(base, streams=mode), policies, seeds)
            res = run_many(configs, jobs=args.jobs, progress=None)
            for r in res:
                runs.setdefault((mode, r.config.policy), []).append(r)
        print(f"\n{grid}x{grid}/{SCENARIOS[grid]}, T = {args.ticks}, {args.seeds} seeds per mode")
        print(f"{'policy':13} {'metric':48} {'default':>17} {'reference':>17} {'welch p':>8} {'mwu p':>8}")
        for policy in policies:
            for metric in METRICS:
                a = np.array([r.metrics[metric] for r in runs[("keyed", policy)]])
                b = np.array([r.metrics[metric] for r in runs[("reference", policy)]])
                pw = stats.ttest_ind(a, b, equal_var=False).pvalue if a.std() + b.std() > 0 else 1.0
                pm = stats.mannwhitneyu(a, b).pvalue if a.std() + b.std() > 0 else 1.0
                flag = " *" if min(pw, pm) < args.alpha else ""
                tests.append((min(pw, pm), grid, policy, metric))
                print(f"{policy:13} {metric:48} {a.mean():9.2f} ({a.std():5.2f}) {b.mean():9.2f} ({b.std():5.2f})"
                      f" {pw:8.3f} {pm:8.3f}{flag}")
    # Holm: reject while p_(k) < alpha / (m - k)
    tests.sort()
    m = len(tests)
    rejected = []
    for k, (p, grid, policy, metric) in enumerate(tests):
        if p < args.alpha / (m - k):
            rejected.append((grid, policy, metric, p))
        else:
            break
    raw = sum(1 for p, *_ in tests if p < args.alpha)
    print(f"\n{m} tests, {raw} below {args.alpha} uncorrected (about {args.alpha * m:.1f} expected by chance); "
          f"{len(rejected)} rejected after Holm's correction. {time.perf_counter() - t0:.0f} s")
    for grid, policy, metric, p in rejected:
        print(f"  DIFFERENT: {grid}x{grid} {policy} {metric} (p = {p:.2g})")
    print("verdict:", "same model" if not rejected else "the modes differ")
    return 0 if not rejected else 1


if __name__ == "__main__":
    raise SystemExit(main())
