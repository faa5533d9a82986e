"""The long fuzz run: mutated messages into every brain from the middle of runs, through the
runtime's own admission (sim/fuzz.py), and corrupted States, acknowledgements and turn reports
into the coordinator. Prints what came of them; exits 1 on any crash or hang.

    python benchmarks/fuzz.py                 # 100 000 per brain
    python benchmarks/fuzz.py --messages 20000 --seed 5

With ``--live``, a secured world of processes instead (a keystore of its own, a hub enforcing
the access control, mutual TLS): real messages captured with the coordinator's certificate,
mutated and published into the running world with an agent's certificate and the viewer's.
Prints how many were sent and got past the hub, every process's exit code, whether the
coordinator wrote its result, its violations and refusals; exits 1 on a death, a missing result,
a violation, or a message past the hub on a key its sender may not write.

    python benchmarks/fuzz.py --live                      # 2 000 messages, 6 agents, 60 ticks
    python benchmarks/fuzz.py --live --messages 5000 --agents 10 --ticks 100 --rate 10 --payment society
"""

from __future__ import annotations

import argparse
import logging
import time

from karma_dmapf.coordinator.brain import Phase
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.fuzz import fuzz, snapshot


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=None, help="per brain (100 000), or in all with --live (2 000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--live", action="store_true", help="into a running secured world of processes")
    ap.add_argument("--agents", type=int, default=6, help="with --live")
    ap.add_argument("--grid", type=int, default=5, help="with --live")
    ap.add_argument("--ticks", type=int, default=60, help="with --live")
    ap.add_argument("--rate", type=float, default=10.0, help="with --live: the coordinator's ticks per second")
    ap.add_argument("--policy", default="karma", help="with --live")
    ap.add_argument("--payment", default="peer", choices=["peer", "society", "none"], help="with --live")
    ap.add_argument("--keep", metavar="DIR", help="with --live: keep the keystore, logs and result here")
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)  # the faults it provokes are logged as errors: the table counts them
    if args.live:
        return live_main(args)
    args.messages = args.messages or 100_000
    bad = 0
    print(f"{'world':24} {'brain':22} {'fed':>8} {'admitted':>8} {'gate':>8} {'brain':>7} {'crashes':>7} "
          f"{'hangs':>5} {'slowest ms':>10} {'s':>6}")
    for policy, payment in (("karma", "peer"), ("karma", "society"), ("egoistic", "peer"), ("trip_karma", "peer")):
        cfg = SimConfig(policy=policy, grid=5, agents=6, ticks=60, seed=args.seed, payment=payment)
        cases = [(snapshot(cfg, 20), a, None, f"agent {a}") for a in range(1, 7)]
        for phase, kinds in ((Phase.STATES, ("State",)), (Phase.ACKS, ("AssignAck",)), (Phase.PLANNING, None)):
            cases.append((snapshot(cfg, 20, phase=phase, turns=1), 0, kinds, f"coordinator, {phase.value}"))
        for snap, who, kinds, name in cases:
            t0 = time.perf_counter()
            st = fuzz(snap, who, args.messages, seed=args.seed + who, kinds=kinds)
            bad += len(st.crashes) + len(st.hangs) + (not st.accounted())
            print(f"{policy + '/' + payment:24} {name:22} {st.fed:8d} {st.admitted:8d} {st.turned_away:8d} "
                  f"{st.refused_by_brain:7d} {len(st.crashes):7d} {len(st.hangs):5d} {st.slowest * 1000:10.1f} "
                  f"{time.perf_counter() - t0:6.1f}", flush=True)
            for c in st.crashes[:3] + st.hangs[:3]:
                print("    ", c)
    print("no crash, no hang, every message counted" if bad == 0 else f"FAILED: {bad}")
    return 1 if bad else 0


def allowed(world: str, name: str, key: str) -> bool:
    """Whether identity ``name`` may write ``key`` (its own broadcasts and direct messages, never to itself)."""
    head = f"karma/{world}/{name}/"
    if name == "viewer" or not key.startswith(head):
        return False
    rest = key[len(head):]
    if name == "coordinator":
        return rest in ("all", "events") or (rest.startswith("to/agent-") and rest[9:].isdigit())
    return rest in ("all", "to/coordinator") or (rest.startswith("to/agent-") and rest[9:].isdigit()
                                                and rest != f"to/{name}")


def live_main(args) -> int:
    """``--live``: one secured world of processes under attack from its insiders."""
    import json
    import tempfile
    from pathlib import Path

    from karma_dmapf.sim.fuzz import live

    cfg = SimConfig(policy=args.policy, grid=args.grid, agents=args.agents, ticks=args.ticks, seed=args.seed,
                    payment=args.payment)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="karma-livefuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    out = live(cfg, args.messages or 2_000, work, seed=args.seed, rate=args.rate)
    strays = {who: [k for k in came if not allowed("livefuzz", who, k)] for who, came in out.passed_keys.items()}
    print(f"world: {cfg.agents} agents on {cfg.grid}x{cfg.grid}, {cfg.ticks} ticks at {args.rate:g}/s; "
          f"{out.seeds} real messages captured")
    for who in sorted(out.sent):
        print(f"  {who:12} sent {out.sent[who]:6d}, past the hub {out.passed_hub.get(who, 0):6d}"
              f"{'  on keys it may not write: ' + ', '.join(strays[who][:5]) if strays.get(who) else ''}")
    print(f"  mutated answers to trajectory queries: {out.replies}")
    print("exit codes: " + json.dumps(out.exit_codes) + (f"; ended by the harness: {', '.join(out.stopped)}"
                                                         if out.stopped else ""))
    if out.faults:
        print(f"faults: {len(out.faults)}, of agents {sorted({f['agent'] for f in out.faults})} "
              f"({', '.join(sorted({f['reason'] for f in out.faults}))})")
    print(f"process deaths: {len(out.deaths())}{' (' + ', '.join(out.deaths()) + ')' if out.deaths() else ''}; "
          f"result written: {out.result_written}; violations: {out.violations}; refused by the coordinator: "
          f"{out.rejected}; departed: {out.departed}; {time.perf_counter() - t0:.1f} s")
    bad = bool(out.deaths()) or not out.result_written or out.violations != 0 or any(strays.values())
    if not args.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    print("FAILED" if bad else "no death, the result written, no violation, nothing past the hub it should not pass")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
