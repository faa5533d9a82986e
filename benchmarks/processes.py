"""Real processes on loopback: ticks per second, and messages and bytes per agent per tick.

For 10, 30 and 80 agent processes (5x5, 10x10, 15x15), through a peer mesh and through a
karma-hub, beside the in-process simulator's ticks per second for the same scenario. The
coordinator's wire counters give what it received and sent; per agent and tick that is
about one State, one Tick, and a few messages per planning turn and negotiation.

    python benchmarks/processes.py                    # 10 and 30 agents, mesh and hub
    python benchmarks/processes.py --agents 10,30,80 --ticks 50
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.demo import run_world  # noqa: E402
from engine.config import SimConfig, config_to_args  # noqa: E402
from sim.run import simulate  # noqa: E402

GRID = {10: 5, 30: 10, 80: 15}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", default="10,30")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--policy", default="karma")
    ap.add_argument("--modes", default="mesh,hub")
    args = ap.parse_args()
    print(f"{'scenario':12} {'mode':5} {'ticks/s':>8} {'sim ticks/s':>11} {'msgs in/agent/tick':>18} "
          f"{'bytes in/agent/tick':>19} {'msgs out/tick':>13} {'same as sim':>11}")
    for n in (int(x) for x in args.agents.split(",")):
        cfg = SimConfig(policy=args.policy, grid=GRID.get(n, 10), agents=n, ticks=args.ticks, seed=41)
        sim = simulate(cfg)
        sim_rate = cfg.ticks / sim.wall_seconds
        for mode in args.modes.split(","):
            out = Path(tempfile.mkdtemp()) / "run.json"
            cli = config_to_args(cfg)
            t0 = time.perf_counter()
            rc = run_world(cli, n, world=f"bench{n}{mode}", hub=mode == "hub", json_out=str(out),
                           timeout=1800)
            total = time.perf_counter() - t0
            if rc != 0:
                print(f"{cfg.grid}x{cfg.grid}/{n:<5} {mode:5} failed (exit {rc})")
                continue
            run = json.loads(out.read_text())["runs"][0]
            wire = run["wire"]
            rate = cfg.ticks / run["wall_seconds"]
            same = all(run[k] == sim.metrics[k] for k in sim.metrics)
            print(f"{cfg.grid}x{cfg.grid}/{n:<5} {mode:5} {rate:8.1f} {sim_rate:11.1f} "
                  f"{wire['received'] / n / cfg.ticks:18.1f} {wire['bytes_received'] / n / cfg.ticks:19.0f} "
                  f"{wire['sent'] / cfg.ticks:13.1f} {str(same):>11}   ({total:.1f} s with start-up)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
