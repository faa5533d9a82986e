"""One robot's death stays one robot's death: real processes through a hub, one agent killed
with SIGKILL at a random moment, against the simulator's run with that agent stopped at the tick
the coordinator declared it gone (``simulate(config, stops={tick: [agent]})``). Prints one line
per (seed, victim, moment) and the count of runs equal to the simulator; exits 1 on any other.

    python benchmarks/deaths.py                    # 30 triples, 5x5 grid, 10 Karma agents
    python benchmarks/deaths.py --triples 5 --seed 7 --policy egoistic
    python benchmarks/deaths.py --keep /tmp/deaths  # keep every process's log

Each process's stderr goes to a log file in the work folder, so a run that differs can be read.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec

from karma_dmapf.cli.options import config_to_args
from karma_dmapf.coordinator.demo import World, command, free_port, wait_for_port
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.run import simulate


def run_with_kill(cfg: SimConfig, victim: int, moment: int, delay: float, work: Path, world: str,
                  timeout: float = 240.0, hub_down: float | None = None,
                  keystore: str | None = None, coordinator_args: tuple[str, ...] = ()
                  ) -> tuple[dict | None, list[dict], str]:
    """Run ``cfg`` over processes through a hub; SIGKILL ``victim`` ``delay`` s after tick
    ``moment`` is recorded (victim 0: the hub, started again ``hub_down`` s later on the same
    port; never, if None). The coordinator's run, its event records, and what went wrong ('' if nothing)."""
    port = free_port()
    endpoint = f"{'tls' if keystore else 'tcp'}/127.0.0.1:{port}"
    secure = ["--keystore", keystore] if keystore else []
    js, ev = work / f"{world}.json", work / f"{world}.jsonl"
    w = World()

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        return w.start(argv, log=str(work / f"{world}.{name}.log"))

    problem = ""
    killed: list[subprocess.Popen] = []
    agents: dict[int, subprocess.Popen] = {}
    try:
        hub_cmd = command("karma-hub") + ["--listen", endpoint, "--world", world] + secure
        hub = start("hub", hub_cmd)
        wait_for_port(port, hub)
        coord = start("coordinator", command("karma-coordinator") + config_to_args(cfg) + [
            "--agents", str(cfg.agents), "--world", world, "--connect", endpoint, "--json", str(js),
            "--events", str(ev), *coordinator_args] + secure)
        agents = {aid: start(f"agent-{aid}", command("karma-agent") + [
            "--id", str(aid), "--world", world, "--connect", endpoint, "--mode", "client", "--orphan-timeout", "5"]
            + secure) for aid in range(1, cfg.agents + 1)}
        agents[0] = hub
        deadline = time.monotonic() + timeout
        while coord.poll() is None and time.monotonic() < deadline:
            if not killed and ev.exists() and ev.read_bytes().count(b"\n") >= moment:
                time.sleep(delay)  # a random moment within the tick, not only between ticks
                agents[victim].send_signal(signal.SIGKILL)
                killed.append(agents[victim])
                if victim == 0 and hub_down is not None:  # the hub, back on its port a moment later
                    hub.wait()
                    time.sleep(hub_down)
                    agents[0] = hub = start("hub-again", hub_cmd)
            time.sleep(0.002)
        if coord.poll() is None:
            problem = f"the run took longer than {timeout:.0f} s"
        elif coord.returncode != 0:
            problem = f"the coordinator exited with {coord.returncode}"
        elif not killed:
            problem = f"the run ended before tick {moment}"
    finally:
        w.stop(grace=5.0)
    deaths = [f"{Path(p.args[0]).name} {p.args}" for p in w.procs
              if p.returncode not in (0, -signal.SIGTERM) and p not in killed]
    if deaths and not problem:
        problem = f"{len(deaths)} other processes ended badly"
    run = json.loads(js.read_text())["runs"][0] if js.exists() else None
    records = [json.loads(line)["record"] for line in ev.read_text().splitlines()] if ev.exists() else []
    return run, records, problem


def differences(run: dict, records: list[dict], cfg: SimConfig) -> list[str]:
    """How the run of processes differs from the simulator's with the same agents stopped at the
    same ticks (metrics, balances, every event record, violations, faults)."""
    stops: dict[int, list] = {}
    for entry in run.get("stopped", []):  # [agent, tick], or [agent, tick, after]: see simulate
        stops.setdefault(entry[1], []).append(entry[0] if len(entry) == 2 else (entry[0], entry[2]))
    sim = simulate(cfg, stops=stops, audit=True)  # as the coordinator of processes audits
    out = []
    want = json.loads(json.dumps(sim.metrics))
    for k in sim.metrics:
        if run.get(k) != want[k]:
            out.append(f"{k}: {run.get(k)} != {want[k]}")
    if run.get("karma_balances") != [float(b) for b in sim.karma_balances]:
        out.append("karma balances differ")
    enc = msgspec.json.Encoder()
    expected = [json.loads(enc.encode(r)) for r in sim.records]
    if len(records) != len(expected):
        out.append(f"{len(records)} event records, {len(expected)} expected")
    for got, exp in zip(records, expected):
        if got != exp:
            out.append(f"the event record of tick {exp['tick']} differs")
            break
    if run.get("violations"):
        out.append(f"{run['violations']} violations")
    if run.get("faults"):
        out.append(f"faults: {run['faults'][:3]}")
    if run.get("departures", {}).get("interlocks"):
        out.append(f"{run['departures']['interlocks']} interlocks")
    return out


def triples(n: int, seed: int, agents: int, ticks: int) -> list[tuple[int, int, int, float]]:
    """``n`` (world seed, victim, tick, delay within the tick) drawn from one seeded generator."""
    rng = random.Random(seed)
    return [(rng.randint(1, 10_000), rng.randint(1, agents), rng.randint(5, ticks - 20), rng.uniform(0.0, 0.08))
            for _ in range(n)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triples", type=int, default=30, help="(seed, victim, moment) triples (default 30)")
    ap.add_argument("--seed", type=int, default=1, help="draws the triples")
    ap.add_argument("--policy", default="karma")
    ap.add_argument("--grid", type=int, default=5)
    ap.add_argument("--agents", type=int, default=10)
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--case", action="append", metavar="SEED:VICTIM:MOMENT",
                    help="run this triple instead of drawn ones (repeatable)")
    ap.add_argument("--hub-restart", type=float, metavar="SECONDS",
                    help="kill the hub instead of an agent, and start it again SECONDS later on its port")
    ap.add_argument("--secure", action="store_true", help="a secured world: mutual TLS and the hub's access control")
    ap.add_argument("--keep", metavar="DIR", help="keep the logs and results in DIR")
    args = ap.parse_args(argv)
    cases = []
    for text in args.case or []:
        try:
            seed, victim, moment = (int(x) for x in text.split(":"))
        except ValueError:
            ap.error(f"--case {text!r}: expected SEED:VICTIM:MOMENT, three integers")
        if not (1 <= victim <= args.agents and 1 <= moment < args.ticks):
            ap.error(f"--case {text!r}: the victim must be 1..{args.agents} and the moment 1..{args.ticks - 1}")
        cases.append((seed, victim, moment, 0.0))
    if args.triples < 1 or args.agents < 2 or args.ticks < 30:
        ap.error("needs --triples >= 1, --agents >= 2, --ticks >= 30")
    if args.hub_restart is not None and not 0 <= args.hub_restart <= 300:
        ap.error("--hub-restart takes 0 to 300 seconds")
    logging.disable(logging.CRITICAL)  # the simulator's replays log the stops they make: the table says it
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="deaths-"))
    work.mkdir(parents=True, exist_ok=True)
    equal = 0
    keystore = None
    if args.secure:
        from karma_dmapf.security.keystore import create

        keystore = str(work / "keys")
        if not Path(keystore).exists():
            create(keystore, "deaths", args.agents)
    print(f"{'seed':>5} {'victim':>6} {'moment':>6} {'delay':>5} {'stopped':>12} {'tasks':>5} {'s':>5}  verdict")
    cases = cases or triples(args.triples, args.seed, args.agents, args.ticks)
    for k, (seed, victim, moment, delay) in enumerate(cases):
        cfg = SimConfig(policy=args.policy, grid=args.grid, agents=args.agents, ticks=args.ticks, seed=seed)
        t0 = time.perf_counter()
        if args.hub_restart is not None:
            victim = 0  # the hub
        world = "deaths" if keystore else f"death{k}"  # (a keystore is for one world)
        run, records, problem = run_with_kill(cfg, victim, moment, delay, work, world, hub_down=args.hub_restart,
                                              keystore=keystore)
        if keystore:  # the next run's files must not be this one's
            for f in work.glob("deaths.*"):
                f.rename(work / f"death{k}{f.name[len('deaths'):]}")
        diff = [problem] if problem else differences(run, records, cfg) if run else ["no result"]
        equal += not diff
        # agent@tick, and /after for one that died within a tick that needed it
        stopped = ",".join(f"{e[0]}@{e[1]}" + (f"/{e[2]}" if len(e) == 3 else "")
                           for e in (run or {}).get("stopped", []))
        tasks = int((run or {}).get("Completed Tasks", -1))
        print(f"{seed:5d} {victim:6d} {moment:6d} {delay:5.3f} {stopped:>12} {tasks:5d} "
              f"{time.perf_counter() - t0:5.1f}  {'equal' if not diff else '; '.join(diff)}", flush=True)
    print(f"{equal} of {len(cases)} runs equal the simulator with the victim stopped where the coordinator "
          f"declared it gone")
    return 0 if equal == len(cases) else 1


if __name__ == "__main__":
    sys.exit(main())
