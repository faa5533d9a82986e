"""The paper's step order against the corrected one, beside the paper's published numbers.

The paper's code ("v1") plans, tops the pool up to n tasks, assigns and closes deliveries, in
that order; the corrected model ("v2") closes, keeps ceil(n/2) spare tasks, assigns and plans.
With everything else corrected, ``step_order = "v1"`` shows how much of the gap between the
paper's figures and the corrected model the step order alone explains. The paper's parameters:
τ = 0.5, initial balance 0, its Karma is the trip-reset one; 5x5 at T = 400, 15x15 at T = 100
(the 10x10 logs hold non-integer values, MODEL.md §16, and are left out); seeds 41–50.

    python benchmarks/step_order.py                 # 5x5/10 and 15x15/80
    python benchmarks/step_order.py --grids 5 --seeds 41-45
"""

from __future__ import annotations

import argparse
import statistics
import time

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.experiments import paper
from karma_dmapf.sim.batch import run_many
from karma_dmapf.sim.scenario import parse_seeds

SCENARIOS = {5: (10, 400), 15: (80, 100)}
POLICIES = ("token_passing", "egoistic", "utilitarian", "trip_karma")
METRICS = ("Completed Tasks", "A* Calls")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", default="5,15")
    ap.add_argument("--seeds", default="41-50")
    ap.add_argument("--jobs", type=int, default=None)
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    print(f"{'scenario':15} {'policy':13} {'metric':16} {'v2 order':>10} {'v1 order':>10} {'paper (v1)':>10}")
    for grid in (int(g) for g in args.grids.split(",")):
        agents, ticks = SCENARIOS[grid]
        t0 = time.perf_counter()
        configs = [SimConfig(policy=p, grid=grid, agents=agents, ticks=ticks, seed=s, tau=0.5, initial_karma=0,
                             step_order=order)
                   for p in POLICIES for order in ("v2", "v1") for s in seeds]
        results = run_many(configs, jobs=args.jobs)
        by = {}
        for cfg, r in zip(configs, results):
            by.setdefault((cfg.policy, cfg.step_order), []).append(r)
        for p in POLICIES:
            published = paper.efficiency(grid, p).get(agents, {})
            for metric in METRICS:
                v2, v1 = (statistics.mean(r.metrics[metric] for r in by[(p, o)]) for o in ("v2", "v1"))
                ref = published.get(metric)
                print(f"{grid}x{grid}/{agents} T={ticks:<4} {p:13} {metric:16} {v2:10.1f} {v1:10.1f} "
                      f"{ref if ref is None else round(ref, 1)!s:>10}")
            unsafe = sum(len(r.violations) for o in ("v2", "v1") for r in by[(p, o)])
            if unsafe:
                print(f"  {unsafe} safety violations!")
        print(f"  ({len(configs)} runs, {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
