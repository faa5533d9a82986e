"""``karma-coordinator`` (the tick/task service) and ``karma-hub`` (a Zenoh router)."""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
import uuid

from karma_dmapf.cli.files import check_writable
from karma_dmapf.cli.options import OneLineParser, add_config_arguments, add_zenoh_arguments, config_from_args, seconds
from karma_dmapf.cli.zenoh import zenoh_config, zenoh_error
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.metrics import METRIC_KEYS, summarize
from karma_dmapf.protocol import keys
from karma_dmapf.protocol.timing import STEP_TIMEOUT, TURN_TIMEOUT

log = logging.getLogger("karma-coordinator")

#: Exit code when the Zenoh session cannot be opened (for example, the port is taken).
SESSION_FAILED = 3


def _sigterm_is_interrupt() -> None:
    def raise_interrupt(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, raise_interrupt)


def write_result(path: str, result, wire: dict | None = None) -> None:
    """The same JSON as ``karma-sim --json`` for one run (plus what crossed the wire)."""
    row = {"config": result.config.to_dict(), **result.config.profile_row(), **result.row(),
           "wall_seconds": result.wall_seconds,
           "messages": result.message_counts, "wire": wire or {}}
    summary = {result.config.policy: {k: summarize([result.metrics[k]]) for k in METRIC_KEYS}}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump({"runs": [row], "summary": summary}, fh, indent=1)


def _take_over(args, config: SimConfig):
    """The journal's unfinished run to resume and its configuration (its own world and run id
    replace the command line's); (None, ``config``) when its run is over and the file may be
    journaled into afresh."""
    from karma_dmapf.coordinator.journal import load

    resume = load(args.journal)
    if resume.sealed:
        return None, config  # a finished run: overwritten, as --json and --events are
    if not args.resume:
        raise ValueError(f"{args.journal} holds the journal of an unfinished run (tick {len(resume.entries)}): "
                         "take it over with --resume, or journal into another file")
    theirs = SimConfig.from_dict(resume.header.config)
    differ = [k for k, v in theirs.to_dict().items() if config.to_dict().get(k) != v]
    if differ:
        log.warning("resuming the journal's run: its %s differ from the command line's, which are ignored",
                    ", ".join(differ))
    if args.world not in ("default", resume.header.world):
        raise ValueError(f"the journal belongs to world {resume.header.world!r}, not {args.world!r}")
    if args.run_id and args.run_id != resume.header.run:
        raise ValueError(f"the journal belongs to run {resume.header.run!r}, not {args.run_id!r}")
    args.world, args.run_id = resume.header.world, resume.header.run
    return resume, theirs


def build_parser() -> OneLineParser:
    """The command line of ``karma-coordinator``."""
    p = OneLineParser(prog="karma-coordinator", description="The clock, task pool and assignment of one world.")
    add_config_arguments(p)
    p.add_argument("--run-id", help="run id carried by every message (default: random)")
    p.add_argument("--json", metavar="FILE", help="write the run's metrics as JSON (as karma-sim does)")
    p.add_argument("--events", metavar="FILE", help="write the per-tick event record as JSON Lines")
    p.add_argument("--journal", metavar="FILE",
                   help="journal the run (event record and checkpoints, flushed every tick) so that a "
                        "restarted coordinator can resume it; an existing journal is never overwritten")
    p.add_argument("--resume", action="store_true",
                   help="if the --journal file holds a run, take it over where it ends (its configuration, "
                        "run id and world; the agents hold still meanwhile); otherwise start one")
    p.add_argument("--join-timeout", type=seconds, default=60.0, help="seconds to wait for the agents")
    p.add_argument("--step-timeout", type=seconds, default=STEP_TIMEOUT,
                   help=f"seconds without any progress before giving up (default {STEP_TIMEOUT:.0f})")
    p.add_argument("--turn-timeout", type=seconds, default=TURN_TIMEOUT,
                   help=f"seconds a planner, or an answer to a phase, may take from an agent whose process is "
                        f"alive (default {TURN_TIMEOUT:.0f}: on a loaded machine an agent is slow, not dead); one "
                        "that takes longer is stopped where it stands, one whose process is gone at once")
    p.add_argument("--progress", action="store_true", help="show the tick on stderr")
    p.add_argument("--rate", type=seconds, default=0.0, metavar="HZ",
                   help="ticks per second for live demos (default: as fast as possible)")
    p.add_argument("--log", default="warning", choices=("debug", "info", "warning", "error"))
    add_zenoh_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-coordinator``."""
    p = build_parser()
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log.upper(), format="coordinator: %(levelname)s %(message)s")
    resume = None
    try:
        config = config_from_args(args)
        if config.streams != "keyed":
            raise ValueError("processes draw from keyed random streams; the reference streams exist only in karma-sim")
        if args.resume and not args.journal:
            raise ValueError("--resume needs the --journal to resume from")
        if args.journal and os.path.exists(args.journal) and os.path.getsize(args.journal) > 0:
            resume, config = _take_over(args, config)
        for path, what in ((args.json, "the result"), (args.events, "the event record"), (args.journal, "the journal")):
            if path:
                check_writable(path, what)
        zconf = zenoh_config(args, identity=keys.COORDINATOR_NAME)
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    from karma_dmapf.coordinator.runtime import CoordinatorRuntime, DuplicateIdentity, HubLost, StuckError

    if config.profile_line():
        print(config.profile_line(), flush=True)
    _sigterm_is_interrupt()
    try:
        rt = CoordinatorRuntime(config, args.world, zconf, args.run_id or uuid.uuid4().hex[:12],
                                join_timeout=args.join_timeout, step_timeout=args.step_timeout,
                                events_path=args.events, progress=args.progress, turn_timeout=args.turn_timeout,
                                rate=args.rate, journal_path=args.journal, resume=resume)
    except (ValueError, DuplicateIdentity) as exc:
        p.error(str(exc))
    except OSError as exc:
        p.error(f"cannot write {exc.filename or args.events}: {exc.strerror or exc}")
    except Exception as exc:
        sys.stderr.write(f"karma-coordinator: cannot open the zenoh session: {zenoh_error(exc)}\n")
        return SESSION_FAILED
    try:
        result = rt.run()
        if args.json:
            write_result(args.json, result, rt.wire)
        rt.seal()  # only now: a coordinator stopped before this point can be resumed
    except HubLost as exc:  # the ticks run so far, and the result says how it ended
        if args.json:
            write_result(args.json, exc.result, rt.wire)
        sys.stderr.write(f"karma-coordinator: {exc}; the result so far is written\n")
        return 1
    except StuckError as exc:
        sys.stderr.write(f"karma-coordinator: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write(f"karma-coordinator: interrupted at tick {rt.brain.tick}"
                         f"{'; resume it with --resume' if args.journal else ''}\n")
        return 130
    except OSError as exc:
        sys.stderr.write(f"karma-coordinator: cannot write {exc.filename or args.json}: {exc.strerror or exc}\n")
        return 1
    finally:
        rt.close()
    r = result.metrics
    departed = f"; departed from the lockstep model: {result.departures_line()}" if result.departed else ""
    print(f"{config.policy} {config.map_name}/{config.agents} T={config.ticks} seed {config.seed}: "
          f"{r['Completed Tasks']:.0f} tasks, {r['A* Calls']:.0f} A* calls, {len(result.violations)} violations, "
          f"{result.wall_seconds:.2f} s{departed}")
    return 0


def hub_main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-hub``: a Zenoh session in router mode that forwards between peers."""
    p = OneLineParser(prog="karma-hub",
                      description="A Zenoh router for worlds that should not mesh, and for containers.")
    add_zenoh_arguments(p)
    args = p.parse_args(argv)
    if not args.listen:
        args.listen = [f"{'tls' if args.keystore else 'tcp'}/127.0.0.1:7447"]
    try:
        zconf = zenoh_config(args, mode="router", identity=keys.HUB_NAME)
    except ValueError as exc:
        p.error(str(exc))
    import zenoh

    _sigterm_is_interrupt()
    try:
        session = zenoh.open(zconf)
    except Exception as exc:
        sys.stderr.write(f"karma-hub: cannot open the zenoh router: {zenoh_error(exc)}\n")
        return SESSION_FAILED
    print(f"karma-hub: routing on {', '.join(args.listen)}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()


if __name__ == "__main__":
    raise SystemExit(main())
