"""``karma-agent --id N``: one robot as its own process."""

from __future__ import annotations

import logging
import signal
import sys

from karma_dmapf.cli.options import OneLineParser, add_zenoh_arguments, positive_int, seconds
from karma_dmapf.cli.zenoh import zenoh_config, zenoh_error
from karma_dmapf.protocol import keys
from karma_dmapf.protocol.timing import BID_TIMEOUT


def build_parser() -> OneLineParser:
    """The command line of ``karma-agent``."""
    p = OneLineParser(prog="karma-agent", description="One robot: plans, negotiates and drives over Zenoh.")
    p.add_argument("--id", type=positive_int, required=True, help="agent id, 1..n")
    p.add_argument("--orphan-timeout", type=seconds, default=60.0,
                   help="seconds without a coordinator before the agent leaves")
    p.add_argument("--bid-timeout", type=seconds, default=BID_TIMEOUT,
                   help=f"seconds to wait for a Bid from a partner whose process is alive (default {BID_TIMEOUT:.0f}: "
                        "on a loaded machine a partner is slow, not dead); one that does not answer in time, or "
                        "whose process is gone, is an obstacle for that decision")
    p.add_argument("--compiled-search", action="store_true",
                   help="plan with the compiled search kernels (numba: the same routes, faster on large maps, "
                        "about 170 MB more per process); default: the Python search")
    p.add_argument("--log", default="warning", choices=("debug", "info", "warning", "error"))
    add_zenoh_arguments(p)
    return p


def main(argv: list[str] | None = None, runtime=None) -> int:
    """Entry point of ``karma-agent`` (``runtime``: the runtime class, for the fault tests)."""
    p = build_parser()
    args = p.parse_args(argv)
    return run(p, args, runtime)


def run(p: OneLineParser, args, runtime=None) -> int:
    """Start the agent the parsed options describe and serve until the run ends."""
    if args.id < 1:
        p.error("--id must be at least 1")
    logging.basicConfig(level=args.log.upper(), format=f"agent {args.id}: %(levelname)s %(message)s")
    try:
        zconf = zenoh_config(args, identity=keys.identity(args.id))
    except ValueError as exc:
        p.error(str(exc))
    from karma_dmapf.agent.runtime import AgentRuntime, DuplicateIdentity  # zenoh starts only after the checks
    from karma_dmapf.engine.search import use_compiled, warm_kernels

    use_compiled(args.compiled_search)
    if args.compiled_search:
        # loaded (or compiled) now, not by the first search, while a partner's bid timeout runs
        warm_kernels()

    runtime = runtime or AgentRuntime

    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        rt = runtime(args.id, args.world, zconf, orphan_timeout=args.orphan_timeout, bid_timeout=args.bid_timeout)
    except (ValueError, DuplicateIdentity) as exc:
        p.error(str(exc))
    except Exception as exc:  # a zenoh error opening the session: say it in one line
        sys.stderr.write(f"karma-agent: cannot open the zenoh session: {zenoh_error(exc)}\n")
        return 1
    try:
        return rt.run()
    except KeyboardInterrupt:
        return 130
    finally:
        rt.close()


if __name__ == "__main__":
    raise SystemExit(main())
