"""The agent runtime: one robot's brain on its own Zenoh session."""

from __future__ import annotations

import logging
import queue
import time

from agent.brain import AgentBrain
from engine.config import SimConfig
from protocol import keys
from protocol import messages as m
from protocol.codec import encode
from protocol.transport import Dedup, Link

log = logging.getLogger(__name__)


class AgentRuntime:
    """Moves one agent brain's messages over Zenoh until the run ends."""

    def __init__(self, agent_id: int, world: str, zconf, fetch_after: float = 0.05,
                 orphan_timeout: float = 60.0, bid_timeout: float = 2.0) -> None:
        self.bid_timeout = bid_timeout
        self._asked_since: float | None = None
        self.id = agent_id
        self.world = world
        self.fetch_after = fetch_after
        self.orphan_timeout = orphan_timeout
        self.link = Link(world, agent_id, zconf)
        self.brain: AgentBrain | None = None
        self.run_id: str | None = None
        self._early: list[m.Message] = []
        self._dedup = Dedup()
        self._waiting_since: float | None = None
        # Subscribe before announcing presence: the coordinator starts the run once every
        # agent is alive, and by then every agent hears every broadcast.
        self.link.subscribe(keys.everyone(world))
        self.link.subscribe(keys.agent(world, agent_id))
        self.link.watch_liveliness(keys.alive_coordinator(world))
        self.link.serve(keys.trajectory(world, agent_id), self._serve_trajectory)
        self.link.declare_token(keys.alive_agent(world, agent_id))

    def _serve_trajectory(self) -> bytes | None:
        brain = self.brain
        traj = brain.latest_trajectory() if brain is not None else None
        return None if traj is None else encode(traj)

    def _start(self, msg: m.Start) -> None:
        config = SimConfig.from_dict(msg.config)
        if not any(p.agent == self.id for p in msg.poses):
            raise ValueError(f"agent {self.id} is not part of this run ({config.agents} agents)")
        self.run_id = msg.run
        self.brain = AgentBrain(self.id, config, run=msg.run)
        log.info("agent %d joined run %s", self.id, msg.run)
        self.link.send_all(self.brain.handle(msg))
        early, self._early = self._early, []
        for e in early:
            self._deliver(e)

    def _deliver(self, msg: m.Message) -> bool:
        """Hand a message to the brain; True when the run is over for this agent."""
        if not self._dedup.first_time(msg.sender, msg.seq):
            self.link.counters.duplicates += 1
            return False
        if log.isEnabledFor(logging.DEBUG):
            log.debug("handle %s t=%d from %d seq %d", type(msg).__name__, msg.tick, msg.sender, msg.seq)
        if isinstance(msg, m.End):
            self.brain.wire_stats = self.link.counters.totals()
        if isinstance(msg, m.Gone) and msg.agent == self.id:
            log.error("agent %d was declared stopped by the coordinator; leaving", self.id)
            return True
        self.link.send_all(self.handle(msg))
        return self.brain.finished

    def handle(self, msg: m.Message) -> list[m.Envelope]:
        """The brain's answer to one message (the one place a subclass may step in: the fault
        tests make agents that never answer or hang)."""
        return self.brain.handle(msg)

    def _fetch_missing(self) -> None:
        wanted = [keys.trajectory(self.world, aid) for aid in self.brain.wanted()]
        for msg in self.link.query(wanted, self.run_id, timeout=0.5):
            if isinstance(msg, m.Trajectory):
                self.link.send_all(self.brain.handle(msg))

    def run(self) -> int:
        """Serve until the coordinator ends the run (0) or stays away too long (1)."""
        gone_since: float | None = None
        while True:
            try:
                kind, key, data = self.link.inbox.get(timeout=0.02)
            except queue.Empty:
                kind = None
            now = time.monotonic()
            if kind == "gone":
                gone_since = now
                log.warning("agent %d: the coordinator is gone; holding still", self.id)
            elif kind == "alive":
                gone_since = None
            elif kind == "msg":
                msg = self.link.decode(data, self.run_id)
                if msg is not None:
                    if self.brain is None:
                        if isinstance(msg, m.Start):
                            self._start(msg)
                        elif not isinstance(msg, (m.Tick, m.End)):
                            self._early.append(msg)
                    elif self._deliver(msg):
                        return 0
            if self.brain is None:
                if kind is None:
                    self._ask_for_start()
                continue
            if self.brain.asking is not None:
                if self._asked_since is None:
                    self._asked_since = now
                elif now - self._asked_since > self.bid_timeout:
                    self.link.send_all(self.brain.bid_timed_out())
                    self._asked_since = None
            else:
                self._asked_since = None
            if self.brain.wanted():
                if self._waiting_since is None:
                    self._waiting_since = now
                elif now - self._waiting_since > self.fetch_after:
                    log.info("agent %d waits for trajectories of %s; asking for them", self.id,
                             self.brain.wanted())
                    self._fetch_missing()
                    self._waiting_since = now
            else:
                self._waiting_since = None
            if gone_since is not None and now - gone_since > self.orphan_timeout:
                log.error("agent %d: no coordinator for %.0f s; leaving", self.id, self.orphan_timeout)
                return 1

    def _ask_for_start(self) -> None:
        for msg in self.link.query(keys.start(self.world), None, timeout=0.2):
            if isinstance(msg, m.Start):
                self._start(msg)
                return

    def close(self) -> None:
        """Leave the Zenoh network."""
        self.link.close()
