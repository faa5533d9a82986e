"""The coordinator brain: the clock, the task pool and the assignment (DESIGN.md layer 3).

It never plans a path and never decides a negotiation. It hands out planning turns one at a
time, books deliveries, checks safety and keeps the per-tick event record. A tick runs as a
table: the states come in, then the step order's stages (:mod:`engine.steps`) one after the
other, two of which wait for answers (every AssignAck, every PlanDone).

The brain is the phase machine and the message dispatch: it decides when a tick goes on and
which room a message concerns. The rooms share its :class:`~coordinator.state.CoordinatorState`
(and the tick's scratch, the run's books) and send through one :class:`~coordinator.outbox.Outbox`:
the task desk (:mod:`coordinator.desk`), the planning turns (:mod:`coordinator.turns`), the fault
handler (:mod:`coordinator.faults`), checkpoint and resume (:mod:`coordinator.resume`) and the
run's outcome (:mod:`coordinator.result`). No room calls another's methods but through the brain,
except the outcome reading the fault handler's counts.
"""

from __future__ import annotations

import logging
from collections import Counter

from karma_dmapf.coordinator.audit import Auditor, Routes
from karma_dmapf.coordinator.desk import TaskDesk
from karma_dmapf.coordinator.faults import FaultHandler
from karma_dmapf.coordinator.journal import Entry
from karma_dmapf.coordinator.outbox import Outbox
from karma_dmapf.coordinator.result import Outcome
from karma_dmapf.coordinator.resume import Recovery
from karma_dmapf.coordinator.state import CoordinatorState, Phase, RunBooks, TickScratch
from karma_dmapf.coordinator.turns import PlanningTurns
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.policies import POLICIES
from karma_dmapf.engine.results import RunResult
from karma_dmapf.engine.steps import STEP_ORDERS, Stage
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.engine.turn import Rules
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, Envelope

__all__ = ["CoordinatorBrain", "Phase"]

log = logging.getLogger(__name__)


class CoordinatorBrain:
    """Lockstep clock and task service of one run."""

    def __init__(self, config: SimConfig, run: str = "", streams=None,
                 layout: Layout | None = None, audit: bool = False) -> None:
        if layout is not None:
            layout.validate(config)
        self.config, self.layout, self.run = config, layout, run
        self.grid = grid_for(config)
        self.order = STEP_ORDERS[config.step_order]
        self.policy = POLICIES[config.policy]
        self.streams = streams if streams is not None else make_streams(config.streams, config.seed)
        self.ids = list(range(1, config.agents + 1))
        self.state = CoordinatorState(live=set(self.ids), ledger={a: float(config.initial_karma) for a in self.ids})
        self.this_tick = TickScratch()
        self.books = RunBooks()
        self.outbox = Outbox(run, config.agents, self.state)
        #: the simulator's fault injection: {tick: [agent, ...]} whose processes are gone as that tick
        #: begins: they never answer its Tick and are stopped as any process that is gone (agent_lost)
        self.scheduled_stops: dict[int, list[int]] = {}
        self.phase = Phase.NEW
        self.result: RunResult | None = None
        self.rejected: Counter[str] = Counter()  # messages turned away, per "kind: reason"
        self._told: set[tuple[int, str]] = set()  # (sender, kind) already logged
        self.on_record = None  # called with each finished tick's event record
        #: the audit (over processes) needs the keyed streams, whose coins anyone can derive
        if audit and config.streams != "keyed":
            raise ValueError("the audit needs keyed random streams")
        self.auditor = Auditor(self.grid, self.order, Rules.of(config), self.streams, config.initial_karma,
                               self.state.ledger, Routes(self.grid)) if audit else None
        shared = (self.state, self.this_tick, self.books, self.outbox, self.auditor)
        self.desk = TaskDesk(config, layout, self.grid, Traffic.of(config), self.order, self.streams, *shared)
        self.turns = PlanningTurns(self.policy.negotiates, self.streams, self.state, self.this_tick, self.outbox)
        self.fault_handler = FaultHandler(self.grid, *shared)
        self.recovery = Recovery(config, *shared)
        self.outcome = Outcome(config, self.grid, self.order, self.state, self.books, self.fault_handler, self.auditor)
        # the rooms' own books, under the names the runtimes read (never replaced, so always the same)
        self.records, self.completed, self.reports = self.books.records, self.books.completed, self.outcome.reports

    # ------------------------------------------------------------------ what the runtimes read
    tick = property(lambda self: self.state.tick, doc="The current tick.")
    done = property(lambda self: self.result is not None, doc="Whether the run has ended and its result is available.")
    live = property(lambda self: self.state.live, doc="The agents still in the run (the state's own set).")

    @property
    def current_planner(self) -> int | None:
        """The agent whose planning turn is under way, if any."""
        return self.turns.planner() if self.phase is Phase.PLANNING else None

    def _reject(self, msg: m.Message, reason: str) -> list[Envelope]:
        """Turn a message away: counted in the result, logged once per sender and kind."""
        kind = type(msg).__name__
        self.rejected[f"{kind}: {reason}"] += 1
        if (msg.sender, kind) not in self._told:
            self._told.add((msg.sender, kind))
            log.warning("coordinator: rejected a %s from %d at tick %d: %s", kind, msg.sender, self.tick, reason)
        return []

    # ------------------------------------------------------------------ set-up
    def start(self) -> list[Envelope]:
        """Spawn agents and the initial tasks; announce the run."""
        poses = self.desk.place()
        self.phase = Phase.STARTING
        return [(ALL, self.outbox.msg(m.Start, config=self.config.to_dict(), poses=poses))]

    # ------------------------------------------------------------------ dispatch
    def handle(self, msg: m.Message) -> list[Envelope]:
        """React to one message; returns the messages to send."""
        kind = type(msg)
        self.fault_handler.heard(msg)
        handler = self._HANDLERS.get(kind)
        if handler is None:
            if kind in self._OVERHEARD:
                if self.auditor is not None:
                    if msg.sender != self.current_planner and kind is not m.Bid:
                        return self._reject(msg, "a negotiation outside its sender's turn")
                    self.auditor.overhear(msg)
                    # a partner whose process is gone will never bid: stopped now, the planner told
                    out = self._stop_lost(msg.to) if kind is m.Offer and msg.to in self.state.dying else []
                    done = self.this_tick.done
                    if done is not None and self.auditor.heard_all(done):
                        return out + self._turn_done(done)
                    return out
                return []
            return self._reject(msg, "not a message for the coordinator")
        phases = self._PHASES.get(kind)
        if phases is not None and self.phase not in phases:
            return self._reject(msg, f"not expected in phase {self.phase.value}")
        return handler(self, msg)

    def _on_trajectory(self, msg: m.Trajectory) -> list[Envelope]:
        state = self.state
        known = state.trajectories.get(msg.agent)
        if msg.agent in state.live and (known is None or msg.version > known.version):
            # every new route is held to the last (a tick run again after a restart is taken on the
            # agents' word: routes committed while no coordinator listened are missing from its books)
            if self.auditor is not None and self.phase is not Phase.RESUMED and state.tick != self.auditor.unheard:
                wrong = self.auditor.check_route(msg, known, state.tick, state.poses.get(msg.agent))
                if wrong is not None:
                    return self._fault(msg.agent, *wrong)
            state.trajectories[msg.agent] = msg
            self.outbox.book_version(msg.agent, msg.version)
        if self._all_started():
            return self._begin_tick(1)
        if self.phase is Phase.ROUTES:
            return self._next_tick()
        if self.phase is Phase.STATES and msg.agent in state.states:
            return self._states_complete()
        return []

    def _all_started(self) -> bool:
        """Whether the run is starting and every agent still in it has published its start pose."""
        return self.phase is Phase.STARTING and self.state.live <= set(self.state.versions)

    def _begin_tick(self, t: int) -> list[Envelope]:
        if t > self.config.ticks:
            self.phase = Phase.ENDING
            self.state.tick = t - 1
            self.fault_handler.forget_lost()  # a process that is gone sends no Report
            return [(ALL, self.outbox.msg(m.End, expect=self.outbox.take_owed()))]
        self.state.tick = t
        self.phase = Phase.STATES
        self.state.states = {}
        keep = self.this_tick.events if t == 1 and self.config.loop == "benchmark" else []  # the initial tasks
        self.this_tick.restart(events=keep)
        expect = self.outbox.take_owed()
        self.state.dying.update(self.state.live & set(self.scheduled_stops.pop(t, [])))
        return self.freeze_before([(ALL, self.outbox.msg(m.Tick, expect=expect, claims=self.desk.claims(t)))])

    def idle(self) -> list[Envelope]:
        """Run the ticks of a world nobody is left in (no one would ever answer them)."""
        out: list[Envelope] = []
        while not self.state.live - self.state.dying and not self.done:
            if self.phase is Phase.STATES:
                out.extend(self._states_complete())
            elif self.phase is Phase.ENDING:
                out.extend(self._finish())
            else:
                break
        return out

    def _on_state(self, msg: m.State) -> list[Envelope]:
        if msg.tick != self.state.tick:
            return self._reject(msg, f"a state of tick {msg.tick} in tick {self.state.tick}")
        if msg.sender not in self.state.live:
            return self._reject(msg, "from an agent that is not in the run")
        self.state.states[msg.sender] = msg
        return self._states_complete()

    def _states_complete(self) -> list[Envelope]:
        state = self.state
        if not state.live - state.dying <= set(state.states) or state.routes_behind_states():
            return []
        out = []
        if self.auditor is not None:
            faults, taken = self.fault_handler.audit_states()
            for f in faults:
                out.extend(self._fault(f.agent, f.reason, f.detail, f.tick, wake=False, taken=taken))
        # after every State is judged against the books as they stood (a take-out releases tasks:
        # done earlier, an honest State still on its way would contradict them)
        out.extend(self.fault_handler.stop_unreported())
        self.recovery.adopt_deferred()
        self._book_states()
        self.this_tick.stages = list(self.order.stages)
        return out + self._advance()

    # ------------------------------------------------------------------ one tick
    def _book_states(self) -> None:
        """Check the tick's moves, take the new poses, statuses and pickups."""
        state = self.state
        state.states = {a: st for a, st in state.states.items() if a in state.live}
        now = {a: (st.x, st.y, st.heading) for a, st in state.states.items()}
        self.fault_handler.check_moves(now)
        self.desk.book_states(now)

    def _advance(self) -> list[Envelope]:
        """Run the tick's remaining stages until one waits for answers, or end the tick."""
        out: list[Envelope] = []
        while self.this_tick.stages:
            stage = self.this_tick.stages.pop(0)
            sent, waiting = self._STAGES[stage](self)
            out.extend(sent)
            if waiting:
                return out
        return out + self._end_tick()

    # A stage returns what it sends and whether the tick must wait for answers before going on.
    def _close(self) -> tuple[list[Envelope], bool]:
        """Book the deliveries and release their agents."""
        return self.desk.close(), False

    def _top_up(self) -> tuple[list[Envelope], bool]:
        """Spawn tasks until the pool is full."""
        self.desk.top_up()
        return [], False

    def _assign(self) -> tuple[list[Envelope], bool]:
        """Hand out tasks; the tick goes on once every AssignAck is in."""
        out = self.desk.assign() + self.fault_handler.stop_lost_assignees()
        if self.this_tick.assigned:
            self.phase = Phase.ACKS
        return out, bool(self.this_tick.assigned)

    def _on_ack(self, msg: m.AssignAck) -> list[Envelope]:
        refused = self.desk.refuse_ack(msg)
        if refused is not None:
            return self._reject(msg, refused)
        wrong = self.desk.audit_ack(msg)
        if wrong is not None:
            return self._fault(msg.sender, *wrong)
        self.this_tick.acks[msg.task] = msg
        return self._acks_complete()

    def _acks_complete(self) -> list[Envelope]:
        if len(self.this_tick.acks) < len(self.this_tick.assigned):
            return []
        self.desk.book_acks()
        return self._advance()

    def _plan(self) -> tuple[list[Envelope], bool]:
        """The planners of this tick take their turns, one after the other."""
        self.turns.begin()
        self.phase = Phase.PLANNING
        gone, turn = self._next_turn()
        return (gone, False) if turn is None else (gone + [turn], True)

    def _turn_over(self) -> list[Envelope]:
        """The next planner's Turn, or the rest of the tick after the last one."""
        gone, turn = self._next_turn()
        return gone + (self._advance() if turn is None else [turn])

    def _next_turn(self) -> tuple[list[Envelope], Envelope | None]:
        """The next planner's Turn; a planner whose process is gone is stopped instead (the turn is lost)."""
        return self.fault_handler.stop_lost_planners(self.turns.upcoming), self.turns.next()

    def _on_plan_done(self, msg: m.PlanDone) -> list[Envelope]:
        if msg.tick != self.state.tick or self.turns.planner() != msg.sender or self.this_tick.done is not None:
            return self._reject(msg, "not the end of the current planning turn")
        if self.auditor is not None and not self.auditor.heard_all(msg):
            self.this_tick.done = msg  # what it says it sent has not all reached the coordinator yet
            return []
        return self._turn_done(msg)

    def _turn_done(self, msg: m.PlanDone) -> list[Envelope]:
        """Book a finished turn; with the audit, what the turn sent counts as heard, not as said."""
        self.this_tick.done = None
        delivered = msg.delivered
        if self.auditor is not None:
            delivered, wrong = self.auditor.sent_by(msg)
            if wrong is not None:
                for dest, n in delivered:  # the next Tick waits for what the agents really got
                    self.outbox.owe(dest, n, sender=msg.sender)
                return self._fault(msg.sender, *wrong)
        for a in self.turns.book(msg, delivered):
            self._reject(msg, f"a version of agent {a}, whose route the turn did not commit")
        return self._turn_over()

    def _end_tick(self) -> list[Envelope]:
        record = self.this_tick.record(self.state.tick, self.state.states)
        self.books.records.append(record)
        if self.on_record is not None:
            self.on_record(record)
        return self._next_tick()

    def _next_tick(self) -> list[Envelope]:
        """The next Tick, once every route the tick committed (the interlock checks them) and, with
        the audit, every bid to settle is here: until then the world waits in the ROUTES phase."""
        state = self.state
        out = self.fault_handler.stop_lost_owing_routes()
        if any(state.trajectories[a].version < state.versions.get(a, 0) for a in state.live
               if a in state.trajectories) or (self.auditor is not None and self.auditor.missing_bids(state.live)):
            self.phase = Phase.ROUTES
            return out
        if self.auditor is not None:  # the tick's Karma, as the agents settled it
            for f in self.auditor.close_tick(state.tick, state.live):
                if f.agent in state.live:
                    out.extend(self._fault(f.agent, f.reason, f.detail, f.tick, wake=False))
        # (with a Freeze on its way everyone holds still anyway: routes drawn before a robot stopped
        # may still cross its cells, and no one follows them)
        if state.tick < self.config.ticks and not state.freeze and self.fault_handler.interlock():
            state.freeze = True
        self.recovery.keep()
        return out + self._begin_tick(state.tick + 1)

    _STAGES = {Stage.CLOSE: _close, Stage.TOP_UP: _top_up, Stage.ASSIGN: _assign, Stage.PLAN: _plan}

    # ------------------------------------------------------------------ checkpoint and resume
    @classmethod
    def resume(cls, config: SimConfig, run: str, entries: list[Entry], epoch: int,
               audit: bool = False) -> CoordinatorBrain:
        """A brain in the state the journal's last entry left (then :meth:`resume_tick`)."""
        brain = cls(config, run=run, audit=audit)
        if brain.recovery.restore(entries, epoch):
            brain.phase = Phase.RESUMED
        return brain

    def adopt_routes(self, trajectories) -> None:
        """Take the routes committed while no coordinator listened (:meth:`Recovery.adopt`)."""
        # an auditing coordinator takes them once the states of the tick it runs again are checked:
        # those answer the routes of the journal's checkpoint
        if self.auditor is not None and self.phase is Phase.RESUMED:
            self.recovery.defer(trajectories)
        else:
            self.recovery.adopt(trajectories)

    def resume_tick(self) -> list[Envelope]:
        """Start the run again where the journal ends: the Start, or the tick after the last one."""
        if self.auditor is not None:
            self.auditor.unheard = self.state.tick + 1
        if self.phase is not Phase.RESUMED:
            return self.start()
        return self.recovery.resent() + self._begin_tick(self.state.tick + 1)

    # ------------------------------------------------------------------ faults
    def freeze_before(self, out: list[Envelope]) -> list[Envelope]:
        """``out`` with a Freeze put before its Tick if an agent stopped since the last one."""
        return self.fault_handler.freeze_before(out)

    def _fault(self, aid: int, reason: str, detail: str, tick: int | None = None, wake: bool = True,
               taken: set[int] | None = None) -> list[Envelope]:
        """An agent said what the books contradict: recorded, and handled like a stopped agent."""
        self.fault_handler.blame(aid, reason, detail, tick)
        return self.agent_gone(aid, wake=wake, taken=taken)

    def agent_lost(self, aid: int) -> list[Envelope]:
        """An agent's process is gone (its presence vanished): stopped where the simulator's stop of
        the first tick it did not report stops it, or at once if the tick still needs it."""
        now = self.fault_handler.lose(aid, self.phase, self.current_planner)
        if now:
            return self._stop_lost(aid)
        return self._states_complete() if now is False and self.phase is Phase.STATES else []

    def _stop_lost(self, aid: int) -> list[Envelope]:
        """Stop a process that is gone in the middle of a tick that needs it (FaultHandler.take_out's ``after``)."""
        return self.agent_gone(aid, after=self.fault_handler.last_heard.get(aid, 0))

    def agent_gone(self, aid: int, wake: bool = True, taken: set[int] | None = None,
                   after: int | None = None) -> list[Envelope]:
        """An agent stopped for good (crash, kill, lost link, a turn that never ended): out, and not awaited."""
        if aid not in self.state.live or self.phase in (Phase.NEW, Phase.DONE):
            return []
        if self.phase is Phase.ENDING:  # nothing moves any more: just stop waiting for its report
            self.state.live.discard(aid)
            return self._finish() if self.state.live <= set(self.reports) else []
        out = self.fault_handler.take_out(aid, taken, after)
        return out + self._stop_waiting_for(aid) if wake else out

    def _stop_waiting_for(self, aid: int) -> list[Envelope]:
        """Whatever the phase was waiting for from the stopped agent is no longer awaited."""
        this_tick = self.this_tick
        if self.phase is Phase.STATES:
            return self._states_complete()
        if self.phase is Phase.ACKS:  # its task went back to the pool: stop waiting for its acknowledgement
            self.fault_handler.forget_assignments_taken_back()
            return self._acks_complete()
        if self.phase is Phase.PLANNING and self.turns.planner() == aid:
            this_tick.done = None  # what it sent reached the others (their counts are at least the Tick's)
            return self._turn_over()
        if self.phase is Phase.ROUTES:
            return self._next_tick()
        if self._all_started():
            return self._begin_tick(1)
        return []

    def overdue(self) -> list[Envelope]:
        """The runtime's watchdog: the agents the phase still waits for are stopped; the tick goes on."""
        if self.phase is Phase.ROUTES:
            return self.routes_overdue()
        return self.fault_handler.overdue(self.phase, self.current_planner, self.reports, self.agent_gone)

    def routes_overdue(self) -> list[Envelope]:
        """The routes (and bids) the ROUTES phase waits for never came: a fault of their agents."""
        out = self.fault_handler.routes_overdue(self._fault)
        return out + (self._next_tick() if self.phase is Phase.ROUTES else [])

    # ------------------------------------------------------------------ the end
    def _on_report(self, msg: m.Report) -> list[Envelope]:
        if msg.sender not in self.state.status:
            return self._reject(msg, "from an agent that is not in the run")
        wrong = self.outcome.check(msg)
        if wrong is not None:
            return self._fault(msg.sender, *wrong)
        self.reports[msg.sender] = msg
        if self.state.live <= set(self.reports):
            return self._finish()
        return []

    def _finish(self) -> list[Envelope]:
        """Close the books; the Finished message lets the agents leave."""
        self.result = self.outcome.result(self.rejected)
        self.phase = Phase.DONE
        return [(ALL, self.outbox.msg(m.Finished))]

    _HANDLERS = {m.Trajectory: _on_trajectory, m.State: _on_state, m.AssignAck: _on_ack, m.PlanDone: _on_plan_done,
                 m.Report: _on_report}
    #: the phases in which a kind is expected (a kind not listed is taken in any phase)
    _PHASES = {m.State: (Phase.STATES,), m.AssignAck: (Phase.ACKS,), m.PlanDone: (Phase.PLANNING,),
               m.Report: (Phase.ENDING,)}
    #: what agents say to each other: the coordinator overhears it (over processes, to audit it)
    _OVERHEARD = frozenset({m.Levy, m.Offer, m.Bid, m.Decision, m.Restore})
