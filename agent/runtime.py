"""The agent runtime: one robot's brain on its own Zenoh session.

Everything that arrives is admitted by the link first (decoded, of this run, from the sender
its key names, not a repeat, fitting the run's dimensions); the brain checks what needs its
state; and an exception inside the brain is contained: the message is counted as refused, the
process goes on.
"""

from __future__ import annotations

import collections
import logging
import queue
import time

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import World, problem
from karma_dmapf.protocol.codec import encode
from karma_dmapf.protocol.link import Link
from karma_dmapf.protocol.messages import COORDINATOR
from karma_dmapf.protocol.timing import BID_TIMEOUT, HUB_TIMEOUT, PARTNER_GONE_AFTER, PRESENCE_CHECK

log = logging.getLogger(__name__)


class DuplicateIdentity(RuntimeError):
    """Another process is already alive under this agent's id in this world."""


class AgentRuntime:
    """Moves one agent brain's messages over Zenoh until the run ends."""

    def __init__(self, agent_id: int, world: str, zconf, fetch_after: float = 0.05,
                 orphan_timeout: float = 60.0, bid_timeout: float = BID_TIMEOUT) -> None:
        self.bid_timeout = bid_timeout
        self._asked_since: float | None = None
        self._seen_at = self._next_check = 0.0  # when the partner asked was last seen present; checked next
        self.slow_partners = 0  # bids that came only after a presence check: a slow partner, waited for
        self.id = agent_id
        self.world = world
        self.fetch_after = fetch_after
        self.orphan_timeout = orphan_timeout
        self.link = Link(world, agent_id, zconf)
        self.brain: AgentBrain | None = None
        self.run_id: str | None = None
        self.bid_timeouts = 0
        self._early: list[m.Message] = []  # what came before the Start, checked once the run is known
        self._waiting_since: float | None = None
        self._told_not_mine: set[str] = set()
        if self.link.present(keys.alive(world, agent_id)):
            self.link.close()
            raise DuplicateIdentity(f"agent {agent_id} is already alive in world {world!r}; "
                                    "each id may run once")
        # Subscribe before announcing presence: the coordinator starts the run once every
        # agent is alive, and by then every agent hears every broadcast.
        for key in keys.inbox(world, agent_id):
            self.link.subscribe(key)
        self.link.watch_liveliness(keys.alive(world, COORDINATOR))
        self.link.serve(keys.trajectory(world, agent_id), self._serve_trajectory)
        self.link.declare_token(keys.alive(world, agent_id))

    def _serve_trajectory(self) -> bytes | None:
        brain = self.brain
        traj = brain.latest_trajectory() if brain is not None else None
        return None if traj is None else encode(traj)

    def _start(self, msg: m.Start) -> None:
        try:
            config = SimConfig.from_dict(msg.config)
        except (TypeError, ValueError) as exc:
            self.link.refusals.refuse("Start", msg.sender, "config", str(exc))
            return
        bad = problem(msg, World.of(config), self.id)
        if bad is not None:
            self.link.refusals.refuse("Start", msg.sender, *bad)
            return
        if not any(p.agent == self.id for p in msg.poses):
            if msg.run not in self._told_not_mine:
                self._told_not_mine.add(msg.run)
                log.warning("agent %d is not part of run %s (%d agents); waiting for a run that has it",
                            self.id, msg.run, config.agents)
            return
        self.run_id = msg.run
        self.link.gate.dims = World.of(config)
        self.brain = AgentBrain(self.id, config, run=msg.run)
        log.info("agent %d joined run %s", self.id, msg.run)
        self.link.send_all(self.handle(msg))
        early, self._early = self._early, []
        for e in early:
            bad = problem(e, self.link.gate.dims, self.id)
            if bad is not None:
                self.link.refusals.refuse(type(e).__name__, e.sender, *bad)
            elif e.run == msg.run:
                self._deliver(e)

    def _deliver(self, msg: m.Message) -> bool:
        """Hand a message to the brain; True when the run is over for this agent."""
        if log.isEnabledFor(logging.DEBUG):
            log.debug("handle %s t=%d from %d seq %d", type(msg).__name__, msg.tick, msg.sender, msg.seq)
        if isinstance(msg, m.End):
            self.brain.wire_stats = self.wire_stats()
        if isinstance(msg, m.Gone) and msg.agent == self.id:
            log.error("agent %d was declared stopped by the coordinator; leaving", self.id)
            return True
        self.link.send_all(self.handle(msg))
        return self.brain.finished

    def handle(self, msg: m.Message) -> list[m.Envelope]:
        """The brain's answer to one message, with any exception inside the brain contained (the
        one place a subclass may step in: the fault tests make agents that never answer or hang)."""
        try:
            return self.brain.handle(msg)
        except Exception as exc:  # a message the checks let through must never end the process
            self.link.counters.rejected += 1
            self.link.refusals.refuse(type(msg).__name__, msg.sender, "brain error", repr(exc))
            log.debug("the brain failed on %r", msg, exc_info=True)
            return []

    def wire_stats(self) -> dict[str, int]:
        """The transport counters and the refusals, for the final Report: within a Report's bounds
        (the most frequent refusals by name, the rest summed as one), so an agent under attack
        still reports."""
        out = self.link.counters.totals() | {"bid timeouts": self.bid_timeouts, "slow partners": self.slow_partners}
        refused: collections.Counter = collections.Counter()
        for counts in (self.link.refusals.counts, self.brain.refusals.counts if self.brain is not None else {}):
            for key, n in counts.items():
                refused[f"refused {key}"[:m.MAX_NAME]] += n
        room = m.MAX_COUNTS - len(out) - 1
        kept = refused.most_common(room)
        out.update(kept)
        rest = sum(refused.values()) - sum(n for _, n in kept)
        if rest:
            out["refused others"] = rest
        return out

    def _fetch_missing(self) -> None:
        wanted = [keys.trajectory(self.world, aid) for aid in self.brain.wanted()]
        for msg in self.link.query(wanted, self.run_id, timeout=0.5):
            if isinstance(msg, m.Trajectory):
                self.link.send_all(self.handle(msg))

    def _take(self, key: str, data: bytes) -> bool:
        """One sample; True when the run is over for this agent."""
        msg = self.link.admit(key, data, self.run_id)
        if msg is None:
            return False
        if self.brain is not None:
            return self._deliver(msg)
        if isinstance(msg, m.Start):
            self._start(msg)
        elif not isinstance(msg, (m.Tick, m.End)) and len(self._early) < 10_000:
            self._early.append(msg)
        return False

    def run(self) -> int:
        """Serve until the coordinator ends the run (0) or stays away too long (1)."""
        gone_since: float | None = None
        hub_checked = 0.0
        while True:
            try:
                kind, key, data = self.link.inbox.get(timeout=0.02)
            except queue.Empty:
                kind = None
            now = time.monotonic()
            if kind == "gone" and data == b"hub":
                pass  # the coordinator's token went with this process's way to the hub: see below
            elif kind == "gone":
                gone_since = now
                log.warning("agent %d: the coordinator is gone; holding still", self.id)
            elif kind == "alive":
                gone_since = None
            elif kind == "msg" and self._take(key, data):
                return 0
            if now - hub_checked > 0.1:
                hub_checked = now
                if self._watch_hub(now):
                    return 1
            if gone_since is not None and self.link.hub_lost_at is not None:
                gone_since = now  # (the coordinator went with the hub: the orphan's clock starts once it is back)
            if self.brain is None:
                if kind is None:
                    self._ask_for_start()
                continue
            if self.link.hub_lost_at is None:  # (nobody can answer while the hub is away)
                self._watch_waits(now)
            if gone_since is not None and now - gone_since > self.orphan_timeout:
                log.error("agent %d: no coordinator for %.0f s; leaving", self.id, self.orphan_timeout)
                return 1

    def _watch_hub(self, now: float) -> bool:
        """A hub that went out of reach is waited for (what it may have lost is published again
        once it is back); True if it stayed away too long and the agent leaves."""
        news = self.link.watch_hub()
        if news == "lost":
            log.warning("agent %d: the hub is out of reach; holding still", self.id)
        elif news == "back":
            log.warning("agent %d: the hub is back", self.id)
            self._asked_since = None  # a bid's wait starts again: the partner could not answer meanwhile
        lost = self.link.hub_lost_at
        if lost is not None and now - lost > max(self.orphan_timeout, HUB_TIMEOUT):
            log.error("agent %d: no hub for %.0f s; leaving", self.id, now - lost)
            return True
        return False

    def _watch_waits(self, now: float) -> None:
        """A partner that does not bid is waited for while its process is alive (up to the bid
        timeout), and is an obstacle once it is gone; missing trajectories are fetched."""
        asking = self.brain.asking
        if asking is not None:
            if self._asked_since is None:
                self._asked_since = self._seen_at = now
                self._next_check = now + PRESENCE_CHECK
            elif now - self._asked_since > self.bid_timeout or (
                    now >= self._next_check and not self._partner_present(asking[0], now)):
                # (one that is gone is normally taken out by the coordinator first: its Gone, not
                # this check, decides the bid, as in the simulator; this is the fallback)
                self.bid_timeouts += 1
                self.link.send_all(self.brain.bid_timed_out())
                self._asked_since = None
        else:
            if self._asked_since is not None and now - self._asked_since > PRESENCE_CHECK:
                self.slow_partners += 1
            self._asked_since = None
        if self.brain.wanted():
            if self._waiting_since is None:
                self._waiting_since = now
            elif now - self._waiting_since > self.fetch_after:
                log.info("agent %d waits for trajectories of %s; asking for them", self.id, self.brain.wanted())
                self._fetch_missing()
                self._waiting_since = now
        else:
            self._waiting_since = None

    def _partner_present(self, partner: int, now: float) -> bool:
        """Whether the partner may still bid: its liveliness token is there, or was lately."""
        self._next_check = now + PRESENCE_CHECK
        if self.link.alive_now(keys.alive(self.world, partner), timeout=PRESENCE_CHECK / 2):
            self._seen_at = now
            return True
        return now - self._seen_at <= PARTNER_GONE_AFTER

    def _ask_for_start(self) -> None:
        for msg in self.link.query(keys.start(self.world), None, timeout=0.2):
            if isinstance(msg, m.Start):
                self._start(msg)
                return

    def close(self) -> None:
        """Leave the Zenoh network."""
        self.link.close()
