"""Simulator speed, default mode, one seed, one core, interpreter start and kernel loading excluded.

Scenarios of the issue: 5x5/10 at T = 400, 10x10/30 and 15x15/80 at T = 100, every policy.
The paper's own code needs about 7 s, 22 s and 200 s for these with Karma on this machine
class (its egoistic runs take several times longer); the target is 25 times faster.

    python benchmarks/sim_speed.py                  # all scenarios, all policies
    python benchmarks/sim_speed.py --grids 5 --repeat 3
    python benchmarks/sim_speed.py --profile 15 --policies egoistic
    python benchmarks/sim_speed.py --search python  # the Python searches (benchmarks/quick_start.py: a fresh process)
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.search import use_compiled, warm_kernels
from karma_dmapf.sim.run import simulate

SCENARIOS = {5: (10, 400), 10: (30, 100), 15: (80, 100)}
PAPER_KARMA_SECONDS = {5: 7.0, 10: 22.0, 15: 200.0}
TARGET = {5: 0.3, 10: 0.9, 15: 8.0}
POLICIES = ("token_passing", "egoistic", "utilitarian", "karma", "trip_karma")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", default="5,10,15")
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--seed", type=int, default=41)
    ap.add_argument("--repeat", type=int, default=1, help="runs per case; the fastest is reported")
    ap.add_argument("--streams", default="keyed", choices=("keyed", "reference"))
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print the N hottest functions")
    ap.add_argument("--search", default="compiled", choices=("compiled", "auto", "python"),
                    help="compiled: kernels loaded up front, on every floor (the default); auto: as a process "
                         "chooses by itself (engine/search/compiled.py); python: the Python searches only")
    args = ap.parse_args()
    if args.search == "compiled":
        # Like the interpreter's start, loading the compiled search kernels (from numba's cache;
        # the first run ever compiles them) is once per process: timed apart, not in the first scenario.
        t0 = time.perf_counter()
        compiled = warm_kernels()
        print(f"search kernels: {'loaded in %.2f s' % (time.perf_counter() - t0) if compiled else 'off (Python)'}")
    else:
        use_compiled(None if args.search == "auto" else False)
        print(f"search kernels: {args.search}")
    print(f"{'scenario':16} {'policy':13} {'seconds':>8} {'target':>7} {'A* calls':>9} {'µs/A*':>7} "
          f"{'ticks/s':>8} {'completed':>9}")
    for grid in (int(g) for g in args.grids.split(",")):
        agents, ticks = SCENARIOS[grid]
        for policy in args.policies.split(","):
            cfg = SimConfig(policy=policy, grid=grid, agents=agents, ticks=ticks, seed=args.seed,
                            streams=args.streams)
            best, result = float("inf"), None
            prof = cProfile.Profile() if args.profile else None
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                if prof:
                    prof.enable()
                result = simulate(cfg)
                if prof:
                    prof.disable()
                best = min(best, time.perf_counter() - t0)
            calls = result.metrics["A* Calls"]
            ok = "ok" if best <= TARGET[grid] else "SLOW"
            print(f"{grid}x{grid}/{agents} T={ticks:<4} {policy:13} {best:8.2f} {TARGET[grid]:6.1f}{ok[0]} "
                  f"{calls:9.0f} {best / max(calls, 1) * 1e6:7.0f} {ticks / best:8.0f} "
                  f"{result.metrics['Completed Tasks']:9.0f}")
            if prof:
                s = io.StringIO()
                pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(args.profile)
                print("\n".join(s.getvalue().splitlines()[6:]))
    print(f"paper code, Karma: {PAPER_KARMA_SECONDS} s; target (25x faster): {TARGET} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
