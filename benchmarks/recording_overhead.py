"""What a Rerun recording adds to the simulator's run time (target: at most 30 %).

10x10/30, T = 100, Karma, seeds 41–45, in this process; interpreter start and the rerun
import are excluded (one warm-up recording first).

    python benchmarks/recording_overhead.py [--seeds 41-45] [--policy karma]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.run import simulate
from karma_dmapf.sim.scenario import parse_seeds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="41-45")
    ap.add_argument("--policy", default="karma")
    ap.add_argument("--grid", type=int, default=10)
    ap.add_argument("--agents", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=3, help="runs of each kind per seed, alternating; the fastest counts")
    args = ap.parse_args()
    from karma_dmapf.viz.sink import RerunSink, open_recording

    out = Path(tempfile.mkdtemp(prefix="rrd-"))
    simulate(SimConfig(grid=5, agents=4, ticks=5), sink=RerunSink(open_recording("warm", record=str(out / "w.rrd"))))
    plain = recorded = 0.0
    size = 0
    for seed in parse_seeds(args.seeds):
        cfg = SimConfig(policy=args.policy, grid=args.grid, agents=args.agents, ticks=100, seed=seed)
        best_plain = best_rec = float("inf")
        for k in range(args.repeat):  # alternate, so a busy moment of the machine hits both
            t = time.perf_counter()
            simulate(cfg)
            best_plain = min(best_plain, time.perf_counter() - t)
            path = out / f"{seed}-{k}.rrd"
            t = time.perf_counter()
            simulate(cfg, sink=RerunSink(open_recording(f"{seed}-{k}", record=str(path))))
            best_rec = min(best_rec, time.perf_counter() - t)
        plain += best_plain
        recorded += best_rec
        size += path.stat().st_size
    extra = (recorded - plain) / plain * 100
    print(f"{args.policy} {args.grid}x{args.grid}/{args.agents}, T = 100, seeds {args.seeds}: "
          f"{plain:.2f} s plain, {recorded:.2f} s recording (+{extra:.0f} %, target <= 30 %), "
          f"{size / 1e6:.1f} MB of recordings")
    return 0 if extra <= 30 else 1


if __name__ == "__main__":
    raise SystemExit(main())
