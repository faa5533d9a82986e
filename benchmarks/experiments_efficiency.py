"""Wall time of the full efficiency analysis (paper Fig. 3) on this machine.

Grids 5, 10, 15 with the paper's agent-count lists, token passing, egoistic, utilitarian and
Karma, seeds 41–50, T = 100, plus 5x5 at the paper's T = 400: 1600 runs, fresh (no cache), on
all cores. The target is under 20 minutes on 2 cores.

    python benchmarks/experiments_efficiency.py [--out DIR] [--jobs N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from karma_dmapf.experiments.cli import make_figures
from karma_dmapf.experiments.report import write
from karma_dmapf.experiments.runner import run_experiment
from karma_dmapf.experiments.spec import load

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="output folder (default: a temporary one)")
    ap.add_argument("--jobs", type=int)
    args = ap.parse_args()
    exp = load(ROOT / "analyses" / "efficiency.toml")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="efficiency-"))
    t0 = time.perf_counter()
    records = run_experiment(exp, out, jobs=args.jobs, fresh=True)
    t1 = time.perf_counter()
    write(exp, records, make_figures(exp, records, out), out)
    t2 = time.perf_counter()
    cpu = sum(r["wall_seconds"] for r in records)
    print(f"{len(records)} runs: {t1 - t0:.0f} s wall for the runs ({cpu:.0f} s of simulation), "
          f"{t2 - t1:.1f} s for figures and report; target < 1200 s. Output: {out}")
    by_grid: dict[str, float] = {}
    for r in records:
        by_grid[r["label"]] = by_grid.get(r["label"], 0.0) + r["wall_seconds"]
    for label, s in by_grid.items():
        print(f"  {label:36} {s:7.0f} s of simulation")
    return 0 if t1 - t0 < 1200 else 1


if __name__ == "__main__":
    raise SystemExit(main())
