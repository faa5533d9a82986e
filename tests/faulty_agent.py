"""A karma-agent with faults, for the fault tests only: ``python -m tests.faulty_agent --mute``
never answers a negotiation; ``--hang-at TICK`` hangs (alive, silent) in its first planning turn
from TICK on; ``--slow SECONDS`` takes that long over every Offer it answers (a loaded machine: alive,
merely slow). Everything else is the production runtime."""

from __future__ import annotations

import logging
import time

from karma_dmapf.agent.cli import build_parser, run
from karma_dmapf.agent.runtime import AgentRuntime
from karma_dmapf.protocol import messages as m

log = logging.getLogger(__name__)


def faulty(mute: bool, hang_at: int, slow: float = 0.0):
    """An AgentRuntime class with the given faults."""

    class FaultyAgentRuntime(AgentRuntime):
        def handle(self, msg: m.Message) -> list[m.Envelope]:
            if mute and isinstance(msg, m.Offer):
                return []
            if slow and isinstance(msg, m.Offer):
                time.sleep(slow)
            if hang_at and isinstance(msg, m.Turn) and msg.tick >= hang_at:
                log.error("agent %d hangs in its turn at tick %d (a fault test)", self.id, msg.tick)
                while True:  # alive (its liveliness token stays), but never answers again
                    time.sleep(3600)
            return super().handle(msg)

    return FaultyAgentRuntime


def main(argv: list[str] | None = None) -> int:
    """``karma-agent`` with --mute and --hang-at."""
    p = build_parser()
    p.add_argument("--mute", action="store_true", help="never answer negotiations")
    p.add_argument("--hang-at", type=int, default=0, metavar="TICK", help="hang in a planning turn from TICK on")
    p.add_argument("--slow", type=float, default=0.0, metavar="SECONDS", help="take this long over every Offer")
    args = p.parse_args(argv)
    return run(p, args, faulty(args.mute, args.hang_at, args.slow))


if __name__ == "__main__":
    raise SystemExit(main())
