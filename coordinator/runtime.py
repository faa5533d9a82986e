"""The coordinator runtime: the tick/task service on its own Zenoh session."""

from __future__ import annotations

import collections
import logging
import queue
import sys
import time

from karma_dmapf.coordinator.brain import CoordinatorBrain, Phase
from karma_dmapf.coordinator.journal import Header, JournalWriter, Resumed, Sealed
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.results import RunResult
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import World
from karma_dmapf.protocol.codec import encode, encode_record, record_line
from karma_dmapf.protocol.link import Link
from karma_dmapf.protocol.timing import AWAY_GRACE, REPORT_GRACE, STEP_TIMEOUT, SUSPECT_GRACE, TURN_TIMEOUT

log = logging.getLogger(__name__)


class StuckError(RuntimeError):
    """A run that made no progress within the step timeout."""


#: The largest count an agent's Report may put in a result (counters beyond are its word, capped).
SELF_REPORTED_CAP = 10**9


class HubLost(StuckError):
    """The hub stayed out of reach longer than the join timeout: the run ends, its result says so."""

    def __init__(self, message: str, result: RunResult) -> None:
        super().__init__(message)
        self.result = result


class DuplicateIdentity(RuntimeError):
    """Another coordinator is already alive in this world."""


class CoordinatorRuntime:
    """Runs one world's clock over Zenoh and returns the same result as the simulator."""

    def __init__(self, config: SimConfig, world: str, zconf, run_id: str, join_timeout: float = 60.0,
                 step_timeout: float = STEP_TIMEOUT, events_path: str | None = None, progress: bool = False,
                 turn_timeout: float = TURN_TIMEOUT, rate: float = 0.0, journal_path: str | None = None,
                 resume: Resumed | None = None) -> None:
        self.turn_timeout = turn_timeout
        self.turn_timeouts = 0  # planners stopped for taking too long
        self.routes_overdue = 0  # ticks that waited too long for committed routes or bids
        self.rate = rate  # ticks per second for live demos (0: as fast as possible)
        self._tick_started = time.monotonic()
        self.config = config
        self.world = world
        self.run_id = run_id
        self.join_timeout = join_timeout
        self.step_timeout = step_timeout
        self.progress = progress
        self.resumed = resume is not None
        # over processes nothing an agent says is taken on its word: the coordinator audits
        if resume is None:
            self.brain = CoordinatorBrain(config, run=run_id, audit=True)
        else:
            self.brain = CoordinatorBrain.resume(config, run_id, resume.entries, resume.epoch, audit=True)
        self.brain.recovery.journaling = journal_path is not None
        self._journal_file: JournalWriter | None = None
        if journal_path is not None:
            self._journal_file = (JournalWriter.begin(journal_path, Header(run_id, world, config.to_dict()))
                                  if resume is None else JournalWriter.take_over(journal_path, resume))
        self._events = open(events_path, "w", encoding="utf-8") if events_path else None
        if self._events is not None:
            # a resumed run's event record starts again from the journal: nothing recorded is lost
            for rec in self.brain.records:
                self._events.write(record_line(config.policy, config.seed, rec))
            self._events.flush()
        self._journaled = len(self.brain.records)
        self.link = Link(world, m.COORDINATOR, zconf)
        # a predecessor killed a moment ago may still be seen for a little while
        if self.link.present(keys.alive(world, m.COORDINATOR), linger=5.0 if self.resumed else 0.0):
            self.link.close()
            raise DuplicateIdentity(f"a coordinator is already alive in world {world!r}")
        self.link.gate.dims = World.of(config)
        self.alive: set[int] = set()
        # agents whose presence went with the hub (not with their processes): judged once it is back
        self._away: set[int] = set()
        self._suspects: dict[int, float] = {}  # tokens gone a moment ago: with their processes, or with the hub?
        self._away_until: float | None = None
        self._hub_checked = 0.0
        self.hub_outages = 0
        self._running = False
        self._start_bytes: bytes | None = None
        self.wire: dict[str, int] = {}
        self._held: collections.deque = collections.deque()  # inbox items read ahead of their turn
        self.phase_seconds: dict[str, float] = collections.defaultdict(float)  # wall time per phase
        # what is sent to it, every broadcast, and (to audit them) the agents' negotiations
        self.link.subscribe(f"karma/{world}/*/to/*")
        self.link.subscribe(keys.broadcasts(world))
        self.link.watch_liveliness(keys.alive_all(world))
        self.link.serve(keys.start(world), lambda: self._start_bytes)
        self.link.serve(keys.history(world), lambda: encode_record(list(self.brain.records[:self._journaled])))
        self.link.declare_token(keys.alive(world, m.COORDINATOR))

    def _presence(self, kind: str, key: str, why: bytes = b"") -> None:
        aid = keys.sender_of(self.world, key)
        if aid is None or aid == m.COORDINATOR:
            return
        if kind == "alive":
            self.alive.add(aid)
            self._away.discard(aid)
            self._suspects.pop(aid, None)
        else:
            self.alive.discard(aid)
            if why == b"hub" or self.link.hub_lost_at is not None:
                self._away.add(aid)  # its token went with this process's way to the hub
                return
            if why != b"judged" and self._running:
                # a hub that dies may take the tokens before its link is seen closed: judged in a moment
                self._suspects[aid] = time.monotonic()
                return
            running = self._running and self.brain.phase not in (Phase.ENDING, Phase.DONE)
            if running and aid in self.brain.live:
                # An agent leaves after its final Report, which may still be on its way: at the
                # end of the run only a missing Report counts (see the grace period in run()).
                log.error("agent %d left the run at tick %d", aid, self.brain.tick)
                self._send(self.brain.agent_lost(aid))

    def _presence_first(self, replies):
        held = []
        while True:
            try:
                item = self.link.inbox.get_nowait()
            except queue.Empty:
                break
            if item[0] in ("alive", "gone"):
                self._presence(*item)
            else:
                held.append(item)
        for item in held:  # everything else keeps its order, ahead of what arrives next
            self._held.append(item)
        return self.brain.freeze_before(replies)

    def _send(self, out) -> None:
        """Journal what is finished, then send: no Tick goes out before the tick before it is
        journaled, so a restarted coordinator never lags behind what agents have executed."""
        self._journal(out)
        self.link.send_all(out)

    def _journal(self, out) -> None:
        for entry in self.brain.recovery.take_entries(out):
            if self._journal_file is not None:
                self._journal_file.write(entry)
        # the event record, one line per finished tick, written as the run goes
        while self._journaled < len(self.brain.records):
            rec = self.brain.records[self._journaled]
            self._journaled += 1
            self.link.put(keys.events(self.world), encode_record(rec))  # reliable: viewers get every tick
            if self._events is not None:
                self._events.write(record_line(self.config.policy, self.config.seed, rec))
                self._events.flush()
            if self.progress and (sys.stderr.isatty() or rec.tick % 25 == 0 or rec.tick == self.config.ticks):
                end = "" if sys.stderr.isatty() else "\n"
                sys.stderr.write(f"\rtick {rec.tick}/{self.config.ticks}{end}")
                sys.stderr.flush()

    def run(self) -> RunResult:
        """Wait for the agents, run every tick, and return the result."""
        want = self._wait_for_agents()
        t0 = self._t0 = time.perf_counter()
        self._open(want)
        self._last = time.monotonic()
        self._turn_of, self._turn_since = None, time.monotonic()
        self._routes_since: float | None = None
        self._waited_for = None  # what the phase watchdog measures: the phase and what came in so far
        self._phase, self._mark = self.brain.phase, time.perf_counter()
        while not self.brain.done:
            self._step()
        if self.progress and sys.stderr.isatty():
            sys.stderr.write("\n")
        self._let_agents_leave()
        return self._result(t0)

    def _wait_for_agents(self) -> set[int]:
        """Every agent of the run alive (a resumed run goes on without the ones that stay away)."""
        want = set(self.brain.live)
        deadline = time.monotonic() + self.join_timeout
        while not want <= self.alive:
            try:
                kind, key, _ = self.link.inbox.get(timeout=0.05)
            except queue.Empty:
                if time.monotonic() > deadline:
                    if self.resumed:
                        break  # the ones still missing stopped while no coordinator was there
                    raise StuckError(f"only {len(want & self.alive)} of {len(want)} agents appeared "
                                     f"within {self.join_timeout:.0f} s (missing: "
                                     f"{sorted(want - self.alive)[:10]})") from None
                continue
            if kind in ("alive", "gone"):
                self._presence(kind, key)
        return want

    def _open(self, want: set[int]) -> None:
        """The Start, or the resumed tick, with the agents that did not come back stopped."""
        if self.resumed:
            self._refresh_trajectories()
            log.warning("resuming run %s after tick %d", self.run_id, self.brain.tick)
        out = self.brain.resume_tick() if self.resumed else self.brain.start()
        if type(out[0][1]) is m.Start:
            self._start_bytes = encode(out[0][1])
        self._running = True
        gone = []
        for aid in sorted(want - self.alive):
            # (stopped as any process that is gone is: once the others have reported the tick)
            log.error("agent %d did not come back to the resumed run; it is stopped", aid)
            gone.extend(self.brain.agent_lost(aid))
        self._send(self.brain.freeze_before(gone + out))

    def _watch_hub(self) -> None:
        """A restarted hub is waited for (every process reconnects, and publishes again what the
        old one may have lost); the agents whose presence went with it and that do not come back
        are stopped as any process that is gone; a hub away past the join timeout ends the run."""
        now = time.monotonic()
        if now - self._hub_checked < 0.1:
            return
        self._hub_checked = now
        news = self.link.watch_hub()
        if news == "lost":
            self.hub_outages += 1
            log.error("the hub is out of reach at tick %d; waiting up to %.0f s for it", self.brain.tick,
                      self.join_timeout)
        elif news == "back":
            log.warning("the hub is back at tick %d; the run goes on", self.brain.tick)
            self._away_until = now + min(self.join_timeout, AWAY_GRACE)
            self._last = now
            self._routes_since, self._turn_since = None, now  # the phase waited for the hub, not for an agent
        lost = self.link.hub_lost_at
        if lost is not None and now - lost > self.join_timeout:
            self.brain.result = result = self.brain.outcome.result(self.brain.rejected)
            result.departures[f"hub away for good at tick {self.brain.tick}"] = 1
            raise HubLost(f"the hub stayed out of reach for {self.join_timeout:.0f} s at tick {self.brain.tick}",
                          self._result(self._t0))
        for aid, since in list(self._suspects.items()):
            if now - since > SUSPECT_GRACE or lost is not None:
                del self._suspects[aid]
                self._presence("gone", keys.alive(self.world, aid), b"hub" if lost is not None else b"judged")
        if self._away_until is not None and now > self._away_until:
            self._away_until = None
            for aid in sorted(self._away - self.alive):
                log.error("agent %d did not come back with the hub; it is stopped", aid)
                self._send(self.brain.agent_lost(aid))
            self._away.clear()

    def _step(self) -> None:
        """One message (or presence news, or a timeout) through the brain."""
        self._watch_hub()
        now = time.perf_counter()
        self.phase_seconds[self._phase.value] += now - self._mark  # where the time goes
        self._phase, self._mark = self.brain.phase, now
        if self._turn_overdue():
            return
        try:
            kind, key, data = self._held.popleft() if self._held else self.link.inbox.get(timeout=0.1)
        except queue.Empty:
            self._send(self.brain.idle())
            self._idle()
            return
        if kind != "msg":
            self._presence(kind, key, data)
            self._last = time.monotonic()
            return
        msg = self.link.admit(key, data, self.run_id)
        if msg is None:
            return
        before = self.brain.tick
        try:
            replies = self.brain.handle(msg)
        except Exception as exc:  # a message the checks let through must never end the run
            self.link.counters.rejected += 1
            self.link.refusals.refuse(type(msg).__name__, msg.sender, "brain error", repr(exc))
            log.debug("the brain failed on %r", msg, exc_info=True)
            return
        if replies or self.brain.done or self.brain.phase is Phase.ENDING:
            self._last = time.monotonic()
        if self.brain.tick != before:
            self._pace()
            # An agent that vanished while this tick was being prepared must be an obstacle
            # before anyone moves: look at presence news first.
            replies = self._presence_first(replies)
        self._send(replies)

    def _turn_overdue(self) -> bool:
        """Stop a planner that never finishes its turn where it stands; give up on states, acks,
        routes, bids and reports that never come (each phase may wait ``turn_timeout``)."""
        if self.link.hub_lost_at is not None:
            return False  # nobody can answer while the hub is away: the wait is the hub's (_watch_hub)
        phase = (self.brain.phase, self.brain.tick, len(self.brain.state.states), len(self.brain.this_tick.acks))
        if self.brain.phase in (Phase.ROUTES, Phase.STATES, Phase.ACKS):
            if self._routes_since is None or self._waited_for != phase:
                self._routes_since, self._waited_for = time.monotonic(), phase
            elif time.monotonic() - self._routes_since > self.turn_timeout:
                self._routes_since = None
                if self.brain.phase is Phase.ROUTES:
                    self.routes_overdue += 1
                self._send(self.brain.overdue())
                self._last = time.monotonic()
                return True
            return False
        self._routes_since = None
        planner = self.brain.current_planner
        if planner != self._turn_of:
            self._turn_of, self._turn_since = planner, time.monotonic()
            return False
        if planner is None or time.monotonic() - self._turn_since <= self.turn_timeout:
            return False
        log.error("agent %d did not finish its turn within %.0f s; it is stopped", planner, self.turn_timeout)
        self.turn_timeouts += 1
        self._send(self.brain.agent_gone(planner))
        self._last = time.monotonic()
        return True

    def _idle(self) -> None:
        """Nothing arrived: give up on missing final reports, or on a run that is stuck."""
        late = time.monotonic() - self._last > min(self.step_timeout / 2, REPORT_GRACE)
        if self.brain.phase is Phase.ENDING and late:
            for aid in sorted(self.brain.live - set(self.brain.reports) - self.alive):
                log.error("agent %d left without its final report", aid)
                self._send(self.brain.agent_gone(aid))
            if self.brain.done:
                return
        if time.monotonic() - self._last > self.step_timeout:
            raise StuckError(f"no progress for {self.step_timeout:.0f} s at tick {self.brain.tick} "
                             f"in phase {self.brain.phase.value!r}") from None

    def _pace(self) -> None:
        """A fixed rate: the next tick starts no sooner than 1/rate after the last one."""
        if self.rate > 0:
            wait = self._tick_started + 1.0 / self.rate - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self._tick_started = time.monotonic()

    def _let_agents_leave(self, grace: float = 3.0) -> None:
        """Stay until the agents have taken the Finished and left (bounded): a coordinator that
        vanished first would make them believe it had died."""
        deadline = time.monotonic() + grace
        while self.alive & set(self.brain.ids) and time.monotonic() < deadline:
            try:
                kind, key, _ = self.link.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            if kind in ("alive", "gone"):
                self._presence(kind, key)

    def _result(self, t0: float) -> RunResult:
        result = self.brain.result
        result.wall_seconds = time.perf_counter() - t0
        result.message_counts = dict(self.link.counters.by_type)
        # an agent's counters are its own word: bounded, kept apart from this process's accounts
        # (self_reported), never added as keys or lines of its own (the rejected table, departures)
        said = {str(aid): {k: min(max(int(n), 0), SELF_REPORTED_CAP) for k, n in report.wire.items()}
                for aid, report in sorted(self.brain.reports.items())}
        agents: collections.Counter = collections.Counter()
        for counts in said.values():
            agents.update(counts)
        # the A* searches each agent says it made (the metric sums them: nobody can count another's)
        for aid in self.brain.ids:
            report = self.brain.reports.get(aid)
            calls = report.astar_calls if report is not None else self.brain.state.last_calls.get(aid, 0)
            said.setdefault(str(aid), {})["A* calls"] = min(max(int(calls), 0), SELF_REPORTED_CAP)
        self.wire = self.link.counters.totals() | {
            "agents": dict(agents), "agents_reporting": sum(1 for r in self.brain.reports.values() if r.wire),
            "hub outages": self.hub_outages,  # (waited out: a run that equals the simulator did not depart)
            "phase_seconds": {k: round(v, 4) for k, v in sorted(self.phase_seconds.items())}}
        # what the processes turned away: the coordinator's link, its brain, and every agent's report
        for key, n in self.link.refusals.counts.items():
            result.rejected[f"coordinator: {key}"] = n
        result.self_reported = said
        result.departures.update({
            "bid timeouts (self-reported)": agents.get("bid timeouts", 0),
            # what the agents turned away (their word, one line): a forgery that reached an agent
            # may have changed the run, and the result must say the run departed
            "rejected messages (self-reported)": min(sum(n for k, n in agents.items() if k.startswith("refused ")),
                                                     SELF_REPORTED_CAP),
            "turn timeouts": self.turn_timeouts,
            "routes overdue": self.routes_overdue,
            "rejected messages": sum(result.rejected.values())})
        return result

    def _refresh_trajectories(self) -> None:
        # Routes committed while no coordinator listened: a robot that stops later must block
        # the next cell of the route it really had.
        self.brain.adopt_routes(self.link.query(keys.trajectories(self.world), self.run_id))

    def seal(self) -> None:
        """Mark the journal's run as over (call once its result is written)."""
        if self._journal_file is not None:
            self._journal_file.write(Sealed())

    def close(self) -> None:
        """Close the journal and the event record, and leave the Zenoh network."""
        if self._journal_file is not None:
            self._journal_file.close()
        if self._events is not None:
            self._events.close()
        self.link.close()
