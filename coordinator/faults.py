"""The coordinator's fault handling (DESIGN.md "Faults and bad input"): what becomes of the
world when an agent stops, lies or never answers, and the safety checks: the tick's moves
judged, and the last safety net before a Tick (the interlock).

A stopped agent's last cell and the next cell of its committed route become obstacles for
everyone; a task it was driving to goes back to the pool, one it carried is lost, and tasks on
the blocked cells are cancelled; everybody holds still (a Freeze) before the next Tick. The
handler says which agents a phase still waits for and which contradict the books; the brain's
phase machine decides what the tick does next.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from karma_dmapf.coordinator.audit import Auditor, Fault
from karma_dmapf.coordinator.outbox import Outbox
from karma_dmapf.coordinator.state import CoordinatorState, Phase, RunBooks, TickScratch
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Trajectory
from karma_dmapf.engine.results import TaskEvent, ViolationRecord
from karma_dmapf.engine.safety import check_tick
from karma_dmapf.engine.tasks import TaskRecord
from karma_dmapf.engine.types import Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, Envelope

log = logging.getLogger(__name__)

#: The most A* searches an agent may say it made in one tick (nobody can check its count: it is its
#: word, bounded; the most measured is 1 839, utilitarian on 15x15 with 80 robots).
MAX_CALLS_PER_TICK = 100_000


def calls_lie(said: int, before: int) -> tuple[str, str] | None:
    """What is wrong with an agent's count of its A* searches, ``said`` after ``before``, if anything."""
    if said < before:
        return "calls", f"{said} A* calls after {before}"
    if said - before > MAX_CALLS_PER_TICK:
        return "calls", f"{said - before} A* calls in one tick (at most {MAX_CALLS_PER_TICK})"
    return None


class FaultHandler:
    """Stopped and faulty agents of one run, the cells they block and the tasks they leave."""

    def __init__(self, grid: Grid, state: CoordinatorState, this_tick: TickScratch, books: RunBooks,
                 outbox: Outbox, auditor: Auditor | None) -> None:
        self.grid, self.state, self.this_tick, self.books, self.outbox = grid, state, this_tick, books, outbox
        self.auditor = auditor
        self.faults: list[Fault] = []
        self.interlocks = 0  # ticks the committed routes would have made two robots meet: everyone held still
        self.stalls = 0  # agents stopped for not answering a phase in time
        self.last_heard: dict[int, int] = {}  # the highest sequence number heard from each agent

    # ------------------------------------------------------------------ who is at fault
    def blame(self, aid: int, reason: str, detail: str, tick: int | None = None) -> None:
        """Record that an agent said what the books contradict (the brain then takes it out)."""
        fault = Fault(aid, self.state.tick if tick is None else tick, reason, detail)
        self.faults.append(fault)
        log.error("agent %d contradicts the books at tick %d (%s): %s; it is taken out", aid, fault.tick, reason,
                  detail)

    def audit_states(self) -> tuple[list[Fault], set[int]]:
        """Every State held to its agent's route, task and ledger: the faults, and the cells others hold now."""
        state, audit = self.state, self.auditor
        faults = []
        if state.tick == audit.unheard:
            return [], set()  # a tick run again: the agents answer from memory, routes of later moments mixed in
        for a in sorted(state.live & state.states.keys()):  # (one whose process is gone may not have reported)
            st = state.states[a]
            held = next((t for t in state.tasks if t.agent == a), None)
            wrong = audit.check_state(st, state.trajectories.get(a), held, state.status.get(a, Status.IDLE))
            if wrong is None and st.picked is not None:
                audit.picked_up(a)
            if wrong is None:
                wrong = audit.check_balance(a, st.balance)
            if wrong is None:
                wrong = calls_lie(st.astar_calls, state.last_calls.get(a, 0))
            if wrong is not None:
                faults.append(Fault(a, state.tick, *wrong))
        audit.reanchor = False
        for f in faults:
            state.states.pop(f.agent, None)  # what it said is not taken: it is stopped where it was seen last
        return faults, self.held_now()

    def held_now(self) -> set[int]:
        """The cells the agents' States of this tick put them on (the others have moved already:
        those cells cannot be blocked for a robot that stops now)."""
        state = self.state
        return {self.grid.cell(st.x, st.y) for a, st in state.states.items() if a in state.live}

    def routes_overdue(self, fault: Callable[..., list[Envelope]]) -> list[Envelope]:
        """The routes (and bids) the ROUTES phase waits for never came: ``fault`` takes their agents out."""
        # a route a negotiation gave an agent and it never published, or (audited) a bid its planner
        # never decided on: the agent broke its word
        state, out = self.state, []
        unpublished = [a for a in sorted(state.live)
                       if a in state.trajectories and state.trajectories[a].version < state.versions.get(a, 0)]
        for a in unpublished:
            out.extend(fault(a, "route", f"route {state.versions[a]} was never published", wake=False))
        if self.auditor is not None:
            for planner, partner, rnd in self.auditor.missing_bids(state.live):
                if planner in state.live:
                    out.extend(fault(planner, "rule", f"a decision on a bid agent {partner} never sent "
                                                      f"(round {rnd})", wake=False))
            self.auditor.keep_only(state.live)
        return out

    def overdue(self, phase: Phase, planner: int | None, reports, take_out: Callable[[int], list[Envelope]]
                ) -> list[Envelope]:
        """The agents ``phase`` (not ROUTES) still waits for are stopped where they stand (``take_out``)."""
        # Each take-out lets the phase stop waiting for that agent; it moves on only once the last
        # late one is out (the others still owe it), so the phase logged is the phase they owed.
        out = []
        for a in self._late(phase, planner, reports):
            if a in self.state.live:
                log.error("agent %d owes the %s phase of tick %d an answer that never came; it is stopped", a,
                          phase.value, self.state.tick)
                self.stalls += 1
                out.extend(take_out(a))
        return out

    def _late(self, phase: Phase, planner: int | None, reports) -> list[int]:
        """The agents that owe ``phase`` an answer, in id order."""
        state, this_tick = self.state, self.this_tick
        if phase is Phase.STATES:
            behind = state.routes_behind_states()
            for a in behind:
                log.error("agent %d reported route %d at tick %d, which it never published", a,
                          state.states[a].version, state.tick)
            # (one whose process is gone is stopped when the others are in, not as late)
            return sorted((state.live - state.dying - set(state.states)) | set(behind))
        if phase is Phase.ACKS:
            return sorted({self.books.by_id[t].agent for t in this_tick.assigned if t not in this_tick.acks})
        if phase is Phase.ENDING:
            return sorted(state.live - set(reports))
        if phase is Phase.PLANNING and planner is not None:
            return [planner]
        return []

    # ------------------------------------------------------------------ a process that is gone
    def heard(self, msg: m.Message) -> None:
        """Note a message of an agent: where a process that dies next fell silent."""
        if msg.sender > 0 and msg.seq > self.last_heard.get(msg.sender, 0):
            self.last_heard[msg.sender] = msg.seq

    def lose(self, aid: int, phase: Phase, planner: int | None) -> bool | None:
        """A process that is gone: True if it must be stopped now (the tick in ``phase`` still waits
        for it), False if it is marked to be stopped at the end of the next STATES phase, None if
        it is not in the run (or marked already)."""
        state = self.state
        if aid not in state.live or aid in state.dying:
            return None
        if phase not in (Phase.STATES, Phase.ACKS, Phase.PLANNING, Phase.ROUTES) or self.owes(aid, phase, planner):
            log.warning("agent %d is gone at tick %d and the %s phase waits for it: it is stopped now", aid,
                        state.tick, phase.value)
            return True
        log.warning("agent %d is gone at tick %d (phase %s); it is stopped once the others have reported", aid,
                    state.tick, phase.value)
        state.dying.add(aid)
        return False

    def stop_lost(self, aid: int) -> list[Envelope]:
        """Take out a process that is gone in the middle of a tick that needs it (see :meth:`take_out`)."""
        return self.take_out(aid, after=self.last_heard.get(aid, 0))

    def stop_unreported(self) -> list[Envelope]:
        """The processes gone before they reported this tick stop at the end of its STATES phase,
        where the simulator's stops do."""
        state, out = self.state, []
        gone = sorted(state.dying - set(state.states))
        taken = self.held_now() if gone else set()
        for aid in gone:
            out.extend(self.take_out(aid, taken))
        return out

    def stop_lost_assignees(self) -> list[Envelope]:
        """An assignee whose process is gone never acknowledges: stopped now, its task back in the pool."""
        this_tick, out = self.this_tick, []
        dead = sorted({self.books.by_id[t].agent for t in this_tick.assigned} & self.state.dying)
        for aid in dead:
            out.extend(self.stop_lost(aid))
        self.forget_assignments_taken_back()
        return out

    def forget_lost(self) -> None:
        """The processes that are gone leave the run without a word (at its end nothing moves)."""
        self.state.live -= self.state.dying
        self.state.dying.clear()

    def forget_assignments_taken_back(self) -> None:
        """The tick's assignments to agents no longer in the run, or of tasks a stopped robot's cells
        cancelled, are awaited no more (an honest acknowledgement of one, sent before its Release
        came, is then refused, not booked)."""
        this_tick, state = self.this_tick, self.state
        pool = {task.id for task in state.tasks}
        this_tick.assigned = [t for t in this_tick.assigned if self.books.by_id[t].agent in state.live and t in pool]
        this_tick.acks = {t: a for t, a in this_tick.acks.items() if t in this_tick.assigned}

    def stop_lost_planners(self, upcoming: Callable[[], int | None]) -> list[Envelope]:
        """The planners next in turn whose processes are gone, stopped (their turns are lost)."""
        out = []
        while (aid := upcoming()) is not None and aid in self.state.dying:
            out.extend(self.stop_lost(aid))
        return out

    def stop_lost_owing_routes(self) -> list[Envelope]:
        """The processes that are gone owing the tick a route: they publish nothing more."""
        return [env for aid in sorted(self.state.dying) if self.owes_route(aid) for env in self.stop_lost(aid)]

    def owes(self, aid: int, phase: Phase, planner: int | None) -> bool:
        """Whether the tick under way (in ``phase``) still waits for an answer, a turn, a bid or a
        route of ``aid`` (a process that is gone: if not, it is stopped once the next tick's States are in)."""
        state, this_tick = self.state, self.this_tick
        if phase is Phase.STATES:
            return aid in state.states and aid in state.routes_behind_states()
        if phase is Phase.ACKS:
            return any(self.books.by_id[t].agent == aid for t in this_tick.assigned if t not in this_tick.acks)
        if phase is Phase.PLANNING and (planner == aid or self._owes_bid(aid)):
            return True
        return self.owes_route(aid)

    def _owes_bid(self, aid: int) -> bool:
        """Whether a planner has asked ``aid`` for a bid it has not given (seen by the audit)."""
        if self.auditor is None:
            return False
        heard = self.auditor.log
        asked = {(o.sender, o.round) for o in heard if type(o) is m.Offer and o.to == aid}
        return bool(asked - {(b.to, b.round) for b in heard if type(b) is m.Bid and b.sender == aid})

    def owes_route(self, aid: int) -> bool:
        """Whether ``aid`` owes the tick a route it committed to, or (audited) a decision on a bid."""
        state = self.state
        traj = state.trajectories.get(aid)
        if traj is not None and traj.version < state.versions.get(aid, 0):
            return True
        return self.auditor is not None and any(p == aid for p, _, _ in self.auditor.missing_bids(state.live))

    # ------------------------------------------------------------------ what a stopped agent leaves
    def take_out(self, aid: int, taken: set[int] | None = None, after: int | None = None) -> list[Envelope]:
        """An agent stopped for good: out of the run, its cells blocked, its tasks released, a Gone first.
        ``after``: it is a process that is gone in the middle of a tick that needed it, and the last
        message heard from it had this number. No stop at a tick's start gives that run, so its
        ``stopped`` entry says where the simulator's stop silences it: [agent, tick, after]."""
        state = self.state
        state.live.discard(aid)
        state.dying.discard(aid)
        state.stopped.append([aid, state.tick] if after is None else [aid, state.tick, after])
        cells = self._block_cells_of(aid, taken)
        out = self._release_tasks_of(aid)
        state.freeze = True
        log.warning("agent %d stopped at tick %d; cells %s blocked", aid, state.tick,
                    [self.grid.xy(c) for c in cells])
        # counted: a planner's Turn, sent on another key, must not overtake it
        self.outbox.owe(ALL, 1)
        out.insert(0, (ALL, self.outbox.msg(m.Gone, agent=aid, cells=[self.grid.xy(c) for c in cells])))
        return out

    def _block_cells_of(self, aid: int, taken: set[int] | None = None) -> list[int]:
        """The stopped agent's last cell and the next cell of its route, now obstacles (but a
        cell another robot stands on: ``taken``, by default the last poses)."""
        state, grid = self.state, self.grid
        last = state.states.get(aid)
        x, y, _ = (last.x, last.y, last.heading) if last is not None else state.poses[aid]
        seen = last.tick if last is not None else state.pose_tick
        cells = [grid.cell(x, y)]
        traj = state.trajectories.get(aid)
        if traj is not None:
            tr = Trajectory.build(grid, aid, traj.version, traj.t0, grid.cell(traj.x, traj.y), traj.heading,
                                  traj.actions)
            k = tr.offset(seen)
            if k + 1 < len(tr.cells) and tr.cells[k + 1] not in cells:
                cells.append(tr.cells[k + 1])
        if taken is None:
            taken = {grid.cell(p[0], p[1]) for a, p in state.poses.items() if a in state.live}
        # A robot that stopped before it reported the tick may or may not have made its move: both
        # cells are blocked, but one another robot has moved onto since shows that it did.
        cells = [c for c in cells if c not in taken] or cells[:1]
        for c in cells:
            state.ghost_cells[c] = aid
        return cells

    def _release_tasks_of(self, aid: int) -> list[Envelope]:
        """Its task back to the pool (or lost, if carried); tasks on blocked cells cancelled."""
        state, out = self.state, []
        for task in list(state.tasks):
            if task.agent != aid:
                continue
            if task.picked is None:
                task.agent, task.assigned, task.min_pickup = None, None, 0
                self.this_tick.events.append(TaskEvent("returned", task.id, aid))
            else:
                self._drop(task)
        # tasks whose pickup or delivery a stopped robot now blocks can never be done
        for task in list(state.tasks):
            if task.pickup in state.ghost_cells or task.delivery in state.ghost_cells:
                holder = task.agent
                self._drop(task)
                if holder is not None and holder in state.live:
                    state.status[holder] = Status.IDLE
                    out.append(self.outbox.send(holder, m.Release, agent=holder, task=task.id,
                                                stopped=state.ghost_cells.get(task.pickup,
                                                                              state.ghost_cells.get(task.delivery))))
        return out

    def _drop(self, task: TaskRecord) -> None:
        """Take a task out of the pool for good: lost if it was carried, else cancelled."""
        self.state.tasks.remove(task)
        task.lost = task.picked is not None
        if task.lost:
            self.books.lost.append(task)
            self.this_tick.lost.append(task)
        self.this_tick.events.append(TaskEvent("lost" if task.lost else "cancelled", task.id, task.agent))

    # ------------------------------------------------------------------ the last safety net
    def check_moves(self, now: dict[int, tuple[int, int, int]]) -> None:
        """Judge the tick's moves (``now``: the reported poses); a violation is recorded, never asserted."""
        state, grid = self.state, self.grid
        found = check_tick(grid, state.tick, {a: p for a, p in state.poses.items() if a in state.live}, now,
                           {grid.xy(c): a for c, a in state.ghost_cells.items()})
        for v in found:
            x, y = v.cell if v.cell else (-1, -1)
            rec = ViolationRecord(v.kind, list(v.agents), x, y)
            self.this_tick.violations.append(rec)
            self.books.violations.append(rec)
            log.warning("safety violation: %s", v.describe())

    def interlock(self) -> bool:
        """Whether the committed routes would make robots meet, swap or hit a stopped one next step."""
        # the coordinator's last safety net: honest routes never trip it
        state, grid, t = self.state, self.grid, self.state.tick
        now, nxt = {}, {}
        for a in state.live:
            x, y, h = state.poses[a]
            here = grid.cell(x, y)
            now[a] = here
            traj = state.trajectories.get(a)
            k = -1 if traj is None else t - traj.t0  # the action its route takes in the next step
            nxt[a] = grid.move(here, h, traj.actions[k])[0] if 0 <= k < len(traj.actions) else here
        at = {}
        for a, c in nxt.items():
            if c in at or c in state.ghost_cells:
                break
            at[c] = a
        else:
            was = {c: a for a, c in now.items()}
            if not any(was.get(c, a) != a and nxt[was[c]] == now[a] for a, c in nxt.items()):
                return False
        self.interlocks += 1
        log.error("the routes committed for tick %d would make robots meet: everyone holds still", t + 1)
        return True

    def freeze_before(self, out: list[Envelope]) -> list[Envelope]:
        """``out`` with a Freeze before its Tick if an agent stopped since the last one."""
        # nobody moves until everyone has planned around the stopped robot
        if not self.state.freeze:
            return out
        for k, (_dest, msg) in enumerate(out):
            if type(msg) is m.Tick:
                self.state.freeze = False
                return out[:k] + [(ALL, self.outbox.msg(m.Freeze))] + out[k:]
        return out
