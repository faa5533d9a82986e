"""Real processes on loopback: ticks per second, and messages and bytes per agent per tick.

For 10, 30 and 80 agent processes (5x5, 10x10, 15x15), through a peer mesh, through a
karma-hub, and through a secured hub (mutual TLS, the access control enforced, every process
with its certificate from a fresh keystore), beside the in-process simulator's ticks per second
for the same scenario. Every
process counts what it receives (agents send theirs with the final Report); the deliveries
per tick are set beside the protocol's budget — n States and Ticks, n per committed route,
and a few per planning turn, negotiation and task — and the coordinator's phase clock
shows where the wall time goes.

    python benchmarks/processes.py                    # 10 and 30 agents: mesh, hub, secured hub
    python benchmarks/processes.py --agents 10,30,80 --ticks 50
    python benchmarks/processes.py --agents 80 --modes hub --bid-timeout 10
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from karma_dmapf.cli.options import config_to_args
from karma_dmapf.coordinator.demo import run_world
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.security.keystore import create
from karma_dmapf.sim.run import simulate

GRID = {10: 5, 30: 10, 80: 15}


def budget(cfg: SimConfig, run: dict, records: list[dict]) -> float:
    """Deliveries the protocol needs, counted from what happened: per tick one Tick to and one
    State from every agent; every committed route to the n - 1 others and the coordinator; a
    Turn and a PlanDone per planner; Offer, Bid and Decision per negotiation; Assign and
    AssignAck per assignment, a Release per delivery, a Restore per restored route; and one
    Start, End, Report and Finished per agent."""
    n, t = cfg.agents, cfg.ticks
    counts = run["messages"]  # what the coordinator received, by type (it hears every route)
    planners = sum(len(r["order"]) for r in records)
    negotiations = sum(len(r["negotiations"]) for r in records)
    restores = sum(len(r["restores"]) for r in records)
    assigned = sum(1 for r in records for e in r["tasks"] if e[0] == "assigned")
    delivered = sum(1 for r in records for e in r["tasks"] if e[0] == "delivered")
    return (2 * n * t + n * counts.get("Trajectory", 0) + 2 * planners + 3 * negotiations + restores
            + 2 * assigned + delivered + n * counts.get("Levy", 0) + 4 * n)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", default="10,30")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--policy", default="karma")
    ap.add_argument("--modes", default="mesh,hub,secure", help="mesh, hub, secure (a secured hub)")
    ap.add_argument("--bid-timeout", type=float, default=None,
                    help="agents' --bid-timeout (raise it for 80 agents on a small machine)")
    args = ap.parse_args()
    if set(args.modes.split(",")) - {"mesh", "hub", "secure"}:
        ap.error(f"--modes: mesh, hub or secure, not {args.modes}")
    agent_args = ["--bid-timeout", str(args.bid_timeout)] if args.bid_timeout else None
    print(f"{'scenario':12} {'mode':6} {'ticks/s':>8} {'sim':>7} {'msgs in':>8} {'bytes in':>9} "
          f"{'deliv/tick':>10} {'budget':>7} {'ratio':>6}  {'time: states / acks / planning':30} same")
    print(f"{'':12} {'':6} {'':>8} {'':>7} {'/agent/tick':>18} {'':>9}")
    for n in (int(x) for x in args.agents.split(",")):
        cfg = SimConfig(policy=args.policy, grid=GRID.get(n, 10), agents=n, ticks=args.ticks, seed=41)
        sim = simulate(cfg)
        sim_rate = cfg.ticks / sim.wall_seconds
        for mode in args.modes.split(","):
            tmp = Path(tempfile.mkdtemp())
            out, events = tmp / "run.json", tmp / "events.jsonl"
            world = f"bench{n}{mode}"
            keystore = None
            if mode == "secure":
                keystore = str(tmp / "keys")
                create(keystore, world, n)
            t0 = time.perf_counter()
            rc = run_world(config_to_args(cfg), n, world=world, hub=mode != "mesh",
                           json_out=str(out), events_out=str(events), timeout=1800,
                           extra_agent_args=agent_args, keystore=keystore)
            total = time.perf_counter() - t0
            if rc != 0:
                print(f"{cfg.grid}x{cfg.grid}/{n:<5} {mode:6} failed (exit {rc})")
                continue
            run = json.loads(out.read_text())["runs"][0]
            records = [json.loads(line)["record"] for line in events.read_text().splitlines()]
            wire, agents = run["wire"], run["wire"]["agents"]
            rate = cfg.ticks / run["wall_seconds"]
            same = all(run[k] == sim.metrics[k] for k in sim.metrics)
            # deliveries over the network: what every process received, less its own broadcasts
            # heard back
            delivered = (wire["received"] - wire["echoes"] + agents["received"] - agents["echoes"]) / cfg.ticks
            need = budget(cfg, run, records) / cfg.ticks
            ph = wire["phase_seconds"]
            spent = sum(ph.values()) or 1.0
            split = " / ".join(f"{100 * ph.get(k, 0.0) / spent:3.0f} %" for k in ("states", "acks", "planning"))
            print(f"{cfg.grid}x{cfg.grid}/{n:<5} {mode:6} {rate:8.1f} {sim_rate:7.1f} "
                  f"{agents['received'] / n / cfg.ticks:8.1f} {agents['bytes_received'] / n / cfg.ticks:9.0f} "
                  f"{delivered:10.1f} {need:7.1f} {delivered / need:6.2f}  {split:30} {same}"
                  f"   ({total:.1f} s with start-up)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
