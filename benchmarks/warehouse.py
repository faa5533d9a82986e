"""Warehouse maps: throughput, ticks/s, A* calls per tick, robots stuck and peak memory, every
policy, one core per run (each run in its own process, so that its peak memory is its own).

The issue's matrix (pickup-and-delivery, T = 500): the Kiva map at 50/100/200/300 robots and
warehouse-10-20-10-2-1 at 100/300/600/1000. Targets: Karma at >= 10 ticks/s with 200 robots
on Kiva and >= 2 ticks/s with 1000 robots on the MovingAI warehouse; 0 violations, 0 robots
stuck for good. Each map runs with the settings of its profile (maps/profiles.toml: make_way and
strict_swaps on both; on the MovingAI warehouse one-way lanes, horizon 10, right of way 50 and a
shelf cap of 400), as karma-sim does; the options below override one. "worked" counts the
robots that delivered a task (under a shelf cap the others waited outside the shelf area).

    python benchmarks/warehouse.py                                  # the whole matrix (hours)
    python benchmarks/warehouse.py --maps kiva --agents 50,100 --ticks 100 --policies karma
    python benchmarks/warehouse.py --jobs 2                         # two runs at a time
    python benchmarks/warehouse.py --maps kiva --agents 50 --ticks 50 --no-lifelong   # a quick look
    python benchmarks/warehouse.py --maps warehouse-10-20-10-2-1 --no-lifelong --shelf-cap 0 --right-of-way 0  # without

Published figures on the Kiva layout (POGEMA's lifelong setting: 4-connected moves, goal
sequences, 256 steps; not the pickup-and-delivery runs above): RHCR 3.49 goals/step at 128
agents, 1.57 at 192; Follower 3.94 at 192.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MATRIX = {"kiva": (50, 100, 200, 300), "warehouse-10-20-10-2-1": (100, 300, 600, 1000)}
POLICIES = ("token_passing", "egoistic", "utilitarian", "karma", "trip_karma")
TARGETS = {("kiva", 200): 10.0, ("warehouse-10-20-10-2-1", 1000): 2.0}  # Karma ticks/s
PUBLISHED = ("POGEMA on wfi_warehouse (lifelong, 4-connected, T = 256): RHCR 3.49 at 128, 1.57 at 192; "
             "Follower 3.94 at 192")

# One run, in a child process: its result as one JSON line (peak memory from the child's rusage).
CHILD = r"""
import json, resource, sys, time
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.run import simulate
cfg = SimConfig(policy=sys.argv[2], map=sys.argv[3], agents=int(sys.argv[4]), ticks=int(sys.argv[5]),
                seed=int(sys.argv[6]), **json.loads(sys.argv[7]))
t0 = time.perf_counter()
r = simulate(cfg)
wall = time.perf_counter() - t0
# the longest a robot went without coming closer to its goal (to the end, if it never did again)
longest = max((cfg.ticks if e["until"] is None else e["until"]) - e["since"] for e in r.stuck) if r.stuck else 0
print(json.dumps({"wall": wall, "longest": longest, "throughput": r.throughput, "astar": r.metrics["A* Calls"],
                  "violations": len(r.violations), "stuck": r.stuck_robots,
                  "stuck_at_end": r.stuck_at_end, "starving": len(r.starving), "delivering": len(r.completed),
                  "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


# One lifelong episode in POGEMA, our planner choosing every action (sim/pogema_host.py).
POGEMA_CHILD = r"""
import json, resource, sys, time, warnings
warnings.simplefilter("ignore")
from karma_dmapf.sim.pogema_host import run_in_pogema
t0 = time.perf_counter()
r = run_in_pogema("kiva", int(sys.argv[3]), int(sys.argv[4]), policy=sys.argv[2], seed=int(sys.argv[5]),
                  **json.loads(sys.argv[6]))
r["wall"] = time.perf_counter() - t0
r["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(r))
"""
LIFELONG = (32, 64, 128, 192)


def run_child(code: str, args: list[str]) -> dict:
    """Run a child script; its last stdout line as JSON, or the error's last line."""
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_one(policy: str, floor: str, agents: int, ticks: int, seed: int, settings: dict) -> dict:
    """One run in a fresh interpreter (``settings``: further SimConfig fields); its figures and
    its peak resident memory (MiB)."""
    return run_child(CHILD, [policy, floor, str(agents), str(ticks), str(seed), json.dumps(settings)])


def fixes(args) -> dict:
    """The settings the command line overrides (``map``: the map's profile gives it)."""
    out: dict = {}
    for flag, name, kind in (("make_way", "make_way", "onoff"), ("strict_swaps", "strict_swaps", "onoff"),
                             ("lanes", "lanes", str), ("horizon", "planning_horizon", int),
                             ("right_of_way", "right_of_way", int), ("shelf_cap", "shelf_cap", int)):
        chosen = getattr(args, flag)
        if chosen != "map":
            out[name] = chosen == "on" if kind == "onoff" else kind(chosen)
    return out


def fixes_text(args, floors: list[str]) -> str:
    """The settings of each map's runs as the tables' headers print them: its profile's, and the overrides."""
    from karma_dmapf.engine.config import SimConfig

    given = fixes(args)
    lines = [SimConfig(map=f, agents=1, **given).profile_line() or f"{f}: no profile settings" for f in floors]
    if given:
        lines.append("given: " + " ".join(f"{k}={v}" for k, v in given.items()))
    return "; ".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", default=",".join(MATRIX), help="maps, comma separated")
    ap.add_argument("--agents", default="", help="robot counts (default: the issue's per map)")
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--ticks", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time (each on its own core)")
    ap.add_argument("--lifelong", action=argparse.BooleanOptionalAction, default=True,
                    help="also POGEMA's lifelong setting on Kiva, with POGEMA's own metric (needs pogema)")
    ap.add_argument("--make-way", choices=("map", "on", "off"), default="map",
                    help="idle robots make way and park farther when they must (default: the map's profile, on)")
    ap.add_argument("--strict-swaps", choices=("map", "on", "off"), default="map",
                    help="a bid's alternative never swaps with the planner's path (default: the map's profile, on; "
                         "without it a bidder can offer the same conflicting route until the round cap)")
    ap.add_argument("--lanes", choices=("map", "one-way", "two-way"), default="map",
                    help="corridors one cell wide driven one way or not (default: the map's profile, one-way on "
                         "the MovingAI warehouse, whose aisles are such corridors, two-way on Kiva)")
    ap.add_argument("--horizon", default="map",
                    help="planning horizon (default: the map's profile, 50 on Kiva, 10 on the MovingAI warehouse)")
    ap.add_argument("--right-of-way", default="map",
                    help="R: a robot standing still that has come no closer to its goal for R ticks claims the "
                         "next cells of its way (default: the map's profile, none on Kiva, 50 on the MovingAI "
                         "warehouse; 0: none)")
    ap.add_argument("--shelf-cap", default="map",
                    help="N: at most N robots in the shelf area or bound for it, the others wait outside "
                         "(default: the map's profile, none on Kiva, 400 on the MovingAI warehouse; 0: none)")
    ap.add_argument("--lifelong-actions", choices=("4-connected", "rotate"), default="4-connected",
                    help="the robots of the lifelong section (default: POGEMA's 4-connected moves)")
    args = ap.parse_args()
    if args.horizon != "map" and not (args.horizon.isdigit() and 1 <= int(args.horizon) <= 1000):
        ap.error(f"--horizon must be 'map' or a number of actions from 1 to 1000, got {args.horizon!r}")
    if args.right_of_way != "map" and not (args.right_of_way.isdigit() and int(args.right_of_way) <= 1_000_000):
        ap.error(f"--right-of-way must be 'map' or a number of ticks from 0 to 1000000, got {args.right_of_way!r}")
    if args.shelf_cap != "map" and not (args.shelf_cap.isdigit() and int(args.shelf_cap) <= 1_000_000):
        ap.error(f"--shelf-cap must be 'map' or a number of robots from 0 to 1000000, got {args.shelf_cap!r}")
    cases = []
    floors = args.maps.split(",")
    for floor in floors:
        if floor not in MATRIX:
            ap.error(f"unknown map {floor!r} (choose {', '.join(MATRIX)})")
        counts = [int(a) for a in args.agents.split(",")] if args.agents else MATRIX[floor]
        cases += [(p, floor, n) for n in counts for p in args.policies.split(",")]
    print(f"pickup-and-delivery, T = {args.ticks}, seed {args.seed}, {fixes_text(args, floors)}, one core per run")
    print(f"{'map':24} {'robots':>6} {'policy':13} {'tasks/tick':>10} {'ticks/s':>8} {'A*/tick':>8} "
          f"{'stuck':>5} {'at end':>6} {'longest':>7} {'viol.':>5} {'peak MiB':>8} {'worked':>6}")
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [(case, pool.submit(run_one, *case, args.ticks, args.seed, fixes(args))) for case in cases]
        for (policy, floor, n), fut in futures:
            r = fut.result()
            if "error" in r:
                print(f"{floor:24} {n:6d} {policy:13} failed: {r['error']}", flush=True)
                continue
            tps = args.ticks / r["wall"]
            target = TARGETS.get((floor, n)) if policy == "karma" else None
            mark = "" if target is None else (" ok" if tps >= target else f" (target {target:g})")
            print(f"{floor:24} {n:6d} {policy:13} {r['throughput']:10.3f} {tps:8.2f} {r['astar'] / args.ticks:8.0f} "
                  f"{r['stuck']:5d} {r['stuck_at_end']:6d} {r['longest']:7d} {r['violations']:5d} "
                  f"{r['peak_mib']:8.0f} {r['delivering']:6d}{mark}", flush=True)
    if args.lifelong:
        lifelong(args)
    print(PUBLISHED)
    return 0


def lifelong(args) -> None:
    """POGEMA's setting on Kiva (lifelong goals, T = 256): our simulator's throughput (goals it
    draws itself) beside POGEMA's own metric for our planner in POGEMA's world (POGEMA's goals)."""
    ticks = 256
    acts = args.lifelong_actions
    print(f"\nlifelong MAPF on kiva, T = {ticks}, seed {args.seed}, {fixes_text(args, ['kiva'])}, {acts} moves"
          + (" (our robots turn before they move; POGEMA's move in 4 directions)" if acts == "rotate" else ""))
    print(f"{'robots':>6} {'policy':13} {'ours goals/tick':>15} {'POGEMA goals/step':>17} {'ticks/s':>8} "
          f"{'stuck':>5} {'viol.':>5}")
    for n in LIFELONG:
        for policy in args.policies.split(","):
            settings = {**fixes(args), "actions": acts}
            ours = run_one(policy, "kiva", n, ticks, args.seed, {**settings, "tasks": "lifelong"})
            pog = run_child(POGEMA_CHILD, [policy, str(n), str(ticks), str(args.seed), json.dumps(settings)])
            if "error" in ours or "error" in pog:
                print(f"{n:6d} {policy:13} failed: {ours.get('error') or pog.get('error')}", flush=True)
                continue
            print(f"{n:6d} {policy:13} {ours['throughput']:15.3f} {pog['pogema_throughput']:17.3f} "
                  f"{ticks / ours['wall']:8.2f} {ours['stuck_at_end']:5d} {ours['violations']:5d}", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
