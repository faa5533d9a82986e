"""The coordinator brain: the clock, the task pool and the assignment (DESIGN.md layer 3).

It never plans a path and never decides a negotiation. It hands out planning turns one at a
time, books deliveries, checks safety and keeps the per-tick event record. A tick runs as a
table: the states come in, then the step order's stages (:mod:`engine.steps`) one after the
other, two of which wait for answers (every AssignAck, every PlanDone).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field, replace
from enum import Enum

import msgspec

from karma_dmapf.coordinator.audit import Auditor, Fault, Routes
from karma_dmapf.coordinator.journal import EPOCH_SEQ, Entry
from karma_dmapf.coordinator.state import CoordinatorState
from karma_dmapf.engine.assignment import Candidate, OpenTask, assign
from karma_dmapf.engine.astar import min_time
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.maps import shelf_area
from karma_dmapf.engine.metrics import run_metrics
from karma_dmapf.engine.policies import POLICIES
from karma_dmapf.engine.reservations import Trajectory
from karma_dmapf.engine.results import AgentRecord, NegotiationRecord, RunResult, TaskEvent, TickRecord, ViolationRecord
from karma_dmapf.engine.right_of_way import claims as claims_of
from karma_dmapf.engine.safety import check_tick, starving
from karma_dmapf.engine.shelf_cap import may_work
from karma_dmapf.engine.steps import STEP_ORDERS, Stage
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.engine.tasks import TaskRecord, spawn_agents, spawn_task
from karma_dmapf.engine.turn import Rules
from karma_dmapf.engine.types import Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, COORDINATOR, COUNTED, Envelope

log = logging.getLogger(__name__)


class Phase(Enum):
    """Where the coordinator is in the run."""

    NEW = "new"  # nothing sent yet
    STARTING = "starting"  # Start sent; waiting for every agent's start trajectory
    STATES = "states"  # Tick sent; waiting for every State
    ACKS = "acks"  # tasks handed out; waiting for every AssignAck
    PLANNING = "planning"  # one planning turn after the other; waiting for its PlanDone
    ROUTES = "routes"  # the tick is over; waiting for the routes it committed before the next Tick
    ENDING = "ending"  # End sent; waiting for every Report
    DONE = "done"  # the result is in
    RESUMED = "resumed"  # rebuilt from a journal; the next call starts the tick again


@dataclass
class TickScratch:
    """What one tick collects on its way (never journaled: a resumed tick starts it afresh)."""

    stages: list[Stage] = field(default_factory=list)  # stages still to run after the current one
    assigned: list[int] = field(default_factory=list)  # tasks handed out, awaiting their AssignAcks
    acks: dict[int, m.AssignAck] = field(default_factory=dict)
    order: list[int] = field(default_factory=list)  # the planners, in turn order
    turn: int = 0  # turns handed out so far
    events: list[TaskEvent] = field(default_factory=list)
    negotiations: list[NegotiationRecord] = field(default_factory=list)
    restores: list[tuple[int, int]] = field(default_factory=list)
    violations: list[ViolationRecord] = field(default_factory=list)
    delivered: list[TaskRecord] = field(default_factory=list)
    lost: list[TaskRecord] = field(default_factory=list)
    task_rng: object = None
    done: m.PlanDone | None = None  # a turn's end, held until what it sent has been overheard


class _Mirror:
    """A fleet vector kept beside one of the state's per-agent books (agent -> n), so that a
    Turn copies one list instead of sorting n pairs; built anew whenever the state holds a new
    dict (a new tick's count, a resumed checkpoint)."""

    def __init__(self, agents: int) -> None:
        self.agents = agents
        self.books: dict[int, int] | None = None
        self.vector: list[int] = []

    def of(self, books: dict[int, int]) -> list[int]:
        """The vector of ``books`` (read only: copy it into a message)."""
        if self.books is not books:
            vector = [0] * self.agents
            for a, n in books.items():
                if 1 <= a <= self.agents:
                    vector[a - 1] = n
            self.books, self.vector = books, vector
        return self.vector

    def set(self, books: dict[int, int], a: int, n: int) -> None:
        """``books[a] = n``, in the vector too."""
        books[a] = n
        if 1 <= a <= self.agents:
            self.of(books)[a - 1] = n


class CoordinatorBrain:
    """Lockstep clock and task service of one run."""

    def __init__(self, config: SimConfig, run: str = "", streams=None,
                 layout: Layout | None = None, audit: bool = False) -> None:
        if layout is not None:
            layout.validate(config)
        self.config = config
        self.layout = layout
        self.run = run
        self.grid = grid_for(config)
        self.order = STEP_ORDERS[config.step_order]
        self.policy = POLICIES[config.policy]
        self.streams = streams if streams is not None else make_streams(config.streams, config.seed)
        self.ids = list(range(1, config.agents + 1))
        self.s = CoordinatorState(live=set(self.ids), ledger={a: float(config.initial_karma) for a in self.ids})
        self.live = self.s.live  # agents still in the run (the state's own set)
        self._versions, self._owed = _Mirror(config.agents), _Mirror(config.agents)  # of s.versions, s.owed
        self.x = TickScratch()
        #: fault injection for the in-process simulator: {tick: [agent, ...]} stop for good
        #: just before that tick begins (as a process killed between two ticks)
        self.scheduled_stops: dict[int, list[int]] = {}
        self.seq = 0
        self.phase = Phase.NEW
        # the run's books beyond the open state: every task, the delivered and the lost ones
        self.by_id: dict[int, TaskRecord] = {}
        self.completed: dict[int, list[TaskRecord]] = {}
        self.lost: list[TaskRecord] = []
        self.reports: dict[int, m.Report] = {}
        self.violations: list[ViolationRecord] = []
        self.records: list[TickRecord] = []
        self.result: RunResult | None = None
        self.rejected: Counter[str] = Counter()  # messages turned away, per "kind: reason"
        self._told: set[tuple[int, str]] = set()  # (sender, kind) already logged
        self.on_record = None  # called with each finished tick's event record
        #: journaling (the process runtime): each finished tick's entry waits here to be written
        self.journaling = False
        self.entries: list[Entry] = []
        self._resend: list[Envelope] = []
        #: the audit (over processes): every agent's word checked against the books; needs the keyed
        #: streams, whose coins anyone can derive
        if audit and config.streams != "keyed":
            raise ValueError("the audit needs keyed random streams")
        self.routes = Routes(self.grid)
        self.auditor = Auditor(self.grid, self.order, Rules.of(config), self.streams, config.initial_karma,
                               self.s.ledger, self.routes) if audit else None
        self.faults: list[Fault] = []
        #: lifelong goals from outside: agent -> goal cell (None: draw them; see sim/fleet.py)
        self.goal_source = None
        self._adopted: list[m.Trajectory] = []  # routes a resumed, auditing coordinator takes after its first states
        self.interlocks = 0  # ticks the committed routes would have made two robots meet: everyone held still
        self.stalls = 0  # agents stopped for not answering a phase in time

    # ------------------------------------------------------------------ small helpers
    @property
    def tick(self) -> int:
        """The current tick."""
        return self.s.tick

    @property
    def done(self) -> bool:
        """Whether the run has ended and its result is available."""
        return self.result is not None

    @property
    def current_planner(self) -> int | None:
        """The agent whose planning turn is under way, if any."""
        if self.phase is Phase.PLANNING and 0 < self.x.turn <= len(self.x.order):
            return self.x.order[self.x.turn - 1]
        return None

    def _msg(self, cls, **kw) -> m.Message:
        self.seq += 1
        return cls(run=self.run, tick=self.s.tick, sender=COORDINATOR, seq=self.seq, **kw)

    def _send(self, dest: int, cls, **kw) -> Envelope:
        """A message, counted for the next ``expect`` of its receiver when its kind is counted."""
        if cls in COUNTED:
            self._owe(dest, 1)
        return dest, self._msg(cls, **kw)

    def _owe(self, dest: int, n: int, sender: int = COORDINATOR) -> None:
        owed = self.s.owed
        for a in (sorted(a for a in self.s.live if a != sender) if dest == ALL else (dest,)):
            self._owed.set(owed, a, owed.get(a, 0) + n)

    def _take_owed(self) -> list[int]:
        """What each agent must have received before the next Tick or End (a fleet vector);
        starts a new count."""
        expect = self._owed.of(self.s.owed).copy() if self.s.owed else []
        self.s.owed = {}
        return expect

    def _book_version(self, agent: int, version: int) -> None:
        """The newest trajectory version of ``agent`` known to exist (the next Turns require it)."""
        if version > self.s.versions.get(agent, 0):
            self._versions.set(self.s.versions, agent, version)

    def _reject(self, msg: m.Message, reason: str) -> list[Envelope]:
        """Turn a message away: counted in the result, logged once per sender and kind."""
        kind = type(msg).__name__
        self.rejected[f"{kind}: {reason}"] += 1
        if (msg.sender, kind) not in self._told:
            self._told.add((msg.sender, kind))
            log.warning("coordinator: rejected a %s from %d at tick %d: %s", kind, msg.sender, self.s.tick, reason)
        return []

    # ------------------------------------------------------------------ set-up
    def start(self) -> list[Envelope]:
        """Spawn agents and the initial tasks; announce the run."""
        cfg, s = self.config, self.s
        if self.layout is not None:
            spawned = [(self.grid.cell(x, y), h) for x, y, h in self.layout.agents]
        else:
            spawned = spawn_agents(self.grid, cfg.agents, self.streams.agent_spawn(), cfg.shelf_cap,
                                   shelf_area(self.grid.map) if cfg.shelf_cap else frozenset())
        poses = []
        for aid, (cell, heading) in zip(self.ids, spawned):
            x, y = self.grid.xy(cell)
            poses.append(m.AgentPose(aid, x, y, heading))
            s.poses[aid] = (x, y, heading)
            s.status[aid] = Status.IDLE
        if self.layout is not None:
            for a, b in self.layout.tasks:
                self._add_task(self.grid.cell(*a), self.grid.cell(*b), 0)
        elif cfg.loop == "benchmark" and cfg.tasks == "delivery":
            # n calls at t = 0; a failed call does not stop the later ones (MODEL.md §4)
            for _ in range(cfg.agents):
                self._spawn_task(0)
        self.phase = Phase.STARTING
        return [(ALL, self._msg(m.Start, config=cfg.to_dict(), poses=poses))]

    def _spawn_task(self, t: int) -> bool:
        s, x = self.s, self.x
        if x.task_rng is None:
            x.task_rng = self.streams.task_spawn(t)
        blocked = {self.grid.cell(px, py) for a, (px, py, _) in s.poses.items() if a in s.live}
        blocked.update(s.ghost_cells)
        for task in s.tasks:
            blocked.add(task.pickup)
            blocked.add(task.delivery)
        cells = spawn_task(self.grid, blocked, x.task_rng)
        if cells is None:
            return False
        self._add_task(cells[0], cells[1], t)
        return True

    def _add_task(self, pickup: int, delivery: int, t: int) -> None:
        # Unique for the whole run (the reference reuses ids after delivery; nothing reads them,
        # so unique ids change no result and keep messages unambiguous).
        self.s.last_task_id += 1
        rec = TaskRecord(self.s.last_task_id, pickup, delivery, t)
        self.s.tasks.append(rec)
        self.by_id[rec.id] = rec
        self.x.events.append(TaskEvent("spawned", rec.id, None, pickup, delivery))

    # ------------------------------------------------------------------ dispatch
    def handle(self, msg: m.Message) -> list[Envelope]:
        """React to one message; returns the messages to send."""
        kind = type(msg)
        handler = self._HANDLERS.get(kind)
        if handler is None:
            if kind in self._OVERHEARD:
                if self.auditor is not None:
                    if msg.sender != self.current_planner and kind is not m.Bid:
                        return self._reject(msg, "a negotiation outside its sender's turn")
                    self.auditor.overhear(msg)
                    done = self.x.done
                    if done is not None and self.auditor.heard_all(done):
                        return self._turn_done(done)
                return []
            return self._reject(msg, "not a message for the coordinator")
        phases = self._PHASES.get(kind)
        if phases is not None and self.phase not in phases:
            return self._reject(msg, f"not expected in phase {self.phase.value}")
        return handler(self, msg)

    def _on_trajectory(self, msg: m.Trajectory) -> list[Envelope]:
        s = self.s
        known = s.trajectories.get(msg.agent)
        if msg.agent in s.live and (known is None or msg.version > known.version):
            if self.auditor is not None and known is not None and msg.version == known.version + 1:
                wrong = self.auditor.check_route(msg, known)
                if wrong is not None:
                    return self._fault(msg.agent, *wrong)
            s.trajectories[msg.agent] = msg
            self._book_version(msg.agent, msg.version)
        if self._all_started():
            return self._begin_tick(1)
        if self.phase is Phase.ROUTES:
            return self._next_tick()
        if self.phase is Phase.STATES and msg.agent in self.s.states:
            return self._states_complete()
        return []

    def _all_started(self) -> bool:
        """Whether the run is starting and every agent still in it has published its start pose."""
        return self.phase is Phase.STARTING and self.s.live <= set(self.s.versions)

    def _begin_tick(self, t: int) -> list[Envelope]:
        if t > self.config.ticks:
            self.phase = Phase.ENDING
            self.s.tick = t - 1
            return [(ALL, self._msg(m.End, expect=self._take_owed()))]
        self.s.tick = t
        self.phase = Phase.STATES
        self.s.states = {}
        keep = self.x.events if t == 1 and self.config.loop == "benchmark" else []  # the initial tasks
        self.x = TickScratch(events=keep)
        expect = self._take_owed()
        out = []
        for aid in self.scheduled_stops.pop(t, []):
            out.extend(self.agent_gone(aid))
        out.append((ALL, self._msg(m.Tick, expect=expect, claims=self._claims(t))))
        return self.freeze_before(out)

    def _claims(self, t: int) -> list[m.Claim]:
        """The right of way of tick ``t`` (:mod:`engine.right_of_way`), from the poses, progress
        and committed routes the coordinator holds at the end of the tick before."""
        s, grid, after = self.s, self.grid, self.config.right_of_way
        if after <= 0 or t < 2:
            return []
        poses = {a: (grid.cell(x, y), h) for a, (x, y, h) in s.poses.items()}  # the stopped block too
        goals = {task.agent: task.delivery if task.picked is not None else task.pickup
                 for task in s.tasks if task.agent is not None and task.agent in s.live}
        since = {a: p[3] for a, p in s.progress.items()}
        moving = set()
        for a in s.live:
            tr = s.trajectories.get(a)
            if tr is not None and any(tr.actions[max(0, t - 1 - tr.t0):]):
                moving.add(a)
        return [m.Claim(a, [grid.xy(c) for c in cells])
                for a, cells in claims_of(grid, poses, goals, since, moving, t - 1, after).items()]

    def idle(self) -> list[Envelope]:
        """Run the ticks of a world nobody is left in (no one would ever answer them)."""
        out: list[Envelope] = []
        while not self.s.live and not self.done:
            if self.phase is Phase.STATES:
                out.extend(self._states_complete())
            elif self.phase is Phase.ENDING:
                out.extend(self._finish())
            else:
                break
        return out

    def _on_state(self, msg: m.State) -> list[Envelope]:
        if msg.tick != self.s.tick:
            return self._reject(msg, f"a state of tick {msg.tick} in tick {self.s.tick}")
        if msg.sender not in self.s.live:
            return self._reject(msg, "from an agent that is not in the run")
        self.s.states[msg.sender] = msg
        return self._states_complete()

    def _states_complete(self) -> list[Envelope]:
        if not self.s.live <= set(self.s.states) or self._routes_behind_states():
            return []
        out = self._audit_states() if self.auditor is not None else []
        if self._adopted:
            adopted, self._adopted = self._adopted, []
            self.adopt_routes(adopted)
        self._book_states()
        self.x.stages = list(self.order.stages)
        return out + self._advance()

    def _routes_behind_states(self) -> list[int]:
        """Agents whose State names a route the coordinator has not heard yet. An agent publishes
        its route and then its State under different keys, which a network may reorder (after a
        Freeze nothing else makes the tick wait for the route): the State is judged when its
        route is here, or the agent is stopped when the phase times out."""
        s = self.s
        return [a for a in sorted(s.live) if a in s.states and a in s.trajectories
                and s.states[a].version > s.trajectories[a].version]

    def _audit_states(self) -> list[Envelope]:
        """The last tick's Karma settled, then every State held to the agent's route, its task
        and the ledger; an agent whose State contradicts them is taken out (as if stopped)."""
        s, audit = self.s, self.auditor
        faults = []
        if s.tick == audit.unheard:
            return []  # a tick run again: the agents answer from memory, routes of later moments mixed in
        for a in sorted(s.live):
            st = s.states[a]
            held = next((t for t in s.tasks if t.agent == a), None)
            wrong = audit.check_state(st, s.trajectories.get(a), held, s.status.get(a, Status.IDLE))
            if wrong is None and st.picked is not None:
                audit.picked_up(a)
            if wrong is None:
                wrong = audit.check_balance(a, st.balance)
            if wrong is None and st.astar_calls < s.last_calls.get(a, 0):
                wrong = ("calls", f"{st.astar_calls} A* calls after {s.last_calls[a]}")
            if wrong is not None:
                faults.append(Fault(a, s.tick, *wrong))
        audit.reanchor = False
        out = []
        for f in faults:
            s.states.pop(f.agent, None)  # what it said is not taken: it is stopped where it was seen last
        # the others have moved already: the cells they stand on now cannot be blocked
        taken = {self.grid.cell(st.x, st.y) for a, st in s.states.items() if a in s.live}
        for f in faults:
            out.extend(self._fault(f.agent, f.reason, f.detail, f.tick, wake=False, taken=taken))
        return out

    # ------------------------------------------------------------------ one tick
    def _book_states(self) -> None:
        """Check the tick's moves, take the new poses, statuses and pickups."""
        s, t, grid = self.s, self.s.tick, self.grid
        s.states = {a: st for a, st in s.states.items() if a in s.live}
        now = {a: (st.x, st.y, st.heading) for a, st in s.states.items()}
        found = check_tick(grid, t, {a: p for a, p in s.poses.items() if a in s.live}, now,
                           {grid.xy(c): a for c, a in s.ghost_cells.items()})
        for v in found:
            x, y = v.cell if v.cell else (-1, -1)
            rec = ViolationRecord(v.kind, list(v.agents), x, y)
            self.x.violations.append(rec)
            self.violations.append(rec)
            log.warning("safety violation: %s", v.describe())
        s.poses.update(now)
        s.pose_tick = t
        for a in sorted(s.live):
            st = s.states[a]
            s.status[a] = st.status
            s.last_calls[a] = st.astar_calls
            if st.picked is not None:
                rec = self.by_id.get(st.picked)
                if rec is not None and rec.picked is None:
                    rec.picked, rec.min_task = t, st.min_task
                    self.x.events.append(TaskEvent("picked", rec.id, a, st.min_task))
        self._watch_progress()

    def _watch_progress(self) -> None:
        """Robots that have come no closer to their goal for ``stuck_after`` ticks (and when they
        got going again): a pickup or delivery drive that stalls is what starvation looks like."""
        s, t, grid, k = self.s, self.s.tick, self.grid, self.config.stuck_after
        goals = {task.agent: task for task in s.tasks if task.agent is not None and task.agent in s.live}
        open_ = {e[0]: e for e in s.stuck if e[2] < 0}
        for a in list(s.progress):
            if a not in goals:
                del s.progress[a]
                if a in open_:
                    open_.pop(a)[2] = t
        for a, task in goals.items():
            x, y, h = s.poses[a]
            picked = 0 if task.picked is None else 1
            d = min_time(grid, grid.cell(x, y), h, task.delivery if picked else task.pickup)
            p = s.progress.get(a)
            if p is None or p[0] != task.id or p[1] != picked or d < p[2]:
                s.progress[a] = [task.id, picked, d, t]
                if a in open_:
                    open_.pop(a)[2] = t
            elif t - p[3] >= k and a not in open_:
                s.stuck.append([a, p[3], -1])
                log.info("agent %d has come no closer to its goal since tick %d", a, p[3])

    def _advance(self) -> list[Envelope]:
        """Run the tick's remaining stages until one waits for answers, or end the tick."""
        out: list[Envelope] = []
        while self.x.stages:
            stage = self.x.stages.pop(0)
            sent, waiting = self._STAGES[stage](self)
            out.extend(sent)
            if waiting:
                return out
        return out + self._end_tick()

    # A stage returns what it sends and whether the tick must wait for answers before going on.
    def _close(self) -> tuple[list[Envelope], bool]:
        """Book the deliveries, in task-list order, and release their agents."""
        s, out = self.s, []
        finished = [task for task in s.tasks if task.agent is not None
                    and s.states[task.agent].at_delivery and s.states[task.agent].task == task.id]
        for task in finished:
            task.completed = s.tick
            s.tasks.remove(task)
            self.completed.setdefault(task.agent, []).append(task)
            self.x.delivered.append(task)
            s.status[task.agent] = Status.IDLE
            self.x.events.append(TaskEvent("delivered", task.id, task.agent))
            delay = max(0, task.delay())
            if self.auditor is not None:
                self.auditor.credit(task.agent, delay)
            out.append(self._send(task.agent, m.Release, agent=task.agent, task=task.id, delay=delay))
        return out, False

    def _top_up(self) -> tuple[list[Envelope], bool]:
        """Spawn tasks until the pool is full, or until no task fits (lifelong: goals are drawn
        when they are handed out)."""
        if (self.layout is not None and not self.layout.spawn_tasks) or self.config.tasks == "lifelong":
            return [], False
        while self.order.pool_short(sum(1 for task in self.s.tasks if task.agent is None), len(self.s.tasks),
                                    len(self.ids)):
            if not self._spawn_task(self.s.tick):
                break
        return [], False

    def _goals(self) -> list[tuple[int, int]]:
        """Lifelong MAPF: a new goal for every idle robot, in id order, a station drawn uniformly
        from those no robot stands on, no stopped robot blocks and no other goal holds (under a
        shelf cap, for the idle robots that may work)."""
        s, grid = self.s, self.grid
        idle = [a for a in sorted(s.live) if s.status[a] == Status.IDLE]
        if not idle:
            return []
        if self.goal_source is not None:  # goals from outside (sim/fleet.py)
            pairs = []
            for a in idle:
                goal = self.goal_source(a)
                if goal is not None:
                    self._add_task(goal, goal, s.tick)
                    pairs.append((a, s.last_task_id))
            return pairs
        if self.config.shelf_cap:
            idle = sorted(self._may_work(idle))
        rng = self.streams.task_spawn(s.tick)
        taken = {grid.cell(px, py) for a, (px, py, _) in s.poses.items() if a in s.live}
        taken.update(s.ghost_cells)
        taken.update(task.pickup for task in s.tasks)
        pairs = []
        for a in idle:
            cands = [c for c in grid.task_cells if c not in taken]
            if not cands:
                break
            goal = cands[int(rng.choice(len(cands)))]
            taken.add(goal)
            self._add_task(goal, goal, s.tick)
            pairs.append((a, self.s.last_task_id))
        return pairs

    def _assign(self) -> tuple[list[Envelope], bool]:
        """Hand out tasks; the tick goes on once every AssignAck is in."""
        s, t = self.s, self.s.tick
        if self.config.tasks == "lifelong":
            return self._hand_out(self._goals())
        cands = []
        idle = [a for a in sorted(s.live) if s.status[a] == Status.IDLE]
        allowed = self._may_work(idle) if self.config.shelf_cap else set(idle)
        for a in sorted(s.live):
            st = s.status[a]
            if (st == Status.IDLE and a in allowed) or st == Status.CARRY:
                state = s.states[a]
                delivery = self.by_id[state.task].delivery if st == Status.CARRY else None
                cands.append(Candidate(a, st, self.grid.cell(state.x, state.y), state.heading, state.remaining,
                                       delivery))
        open_tasks = [OpenTask(task.id, task.pickup, task.spawned) for task in s.tasks if task.agent is None]
        if not cands or not open_tasks:
            return [], False
        # a shuffle of one candidate draws nothing: no generator is needed for it
        shuffle = self.streams.assignment(t) if len(cands) > 1 else None
        return self._hand_out(assign(self.grid, cands, open_tasks, t, self.config.alpha, shuffle))

    def _may_work(self, idle: list[int]) -> set[int]:
        """The idle robots that may get work under the shelf cap (:mod:`engine.shelf_cap`)."""
        s, grid = self.s, self.grid
        where = {a: grid.cell(*s.poses[a][:2]) for a in s.live}
        busy = [(a, where[a]) for a in sorted(s.live) if s.status[a] != Status.IDLE]
        return may_work(grid.map, self.config.shelf_cap, [(a, where[a]) for a in idle], busy)

    def _hand_out(self, pairs: list[tuple[int, int]]) -> tuple[list[Envelope], bool]:
        """Send each (agent, task) its Assign; the tick goes on once every AssignAck is in."""
        s, t = self.s, self.s.tick
        out = []
        for a, tid in pairs:
            task = self.by_id[tid]
            task.agent, task.assigned = a, t
            s.status[a] = Status.PICKUP
            px, py = self.grid.xy(task.pickup)
            dx, dy = self.grid.xy(task.delivery)
            out.append(self._send(a, m.Assign, agent=a, task=tid, pickup_x=px, pickup_y=py,
                                  delivery_x=dx, delivery_y=dy))
        self.x.assigned = [tid for _, tid in pairs]
        if self.x.assigned:
            self.phase = Phase.ACKS
        return out, bool(self.x.assigned)

    def _on_ack(self, msg: m.AssignAck) -> list[Envelope]:
        if msg.tick != self.s.tick:
            return self._reject(msg, f"an acknowledgement of tick {msg.tick} in tick {self.s.tick}")
        task = self.by_id.get(msg.task)
        if task is None or task.agent != msg.sender or msg.task not in self.x.assigned:
            return self._reject(msg, f"task {msg.task} was not handed to agent {msg.sender} in this tick")
        if msg.task in self.x.acks:
            return self._reject(msg, f"task {msg.task} is acknowledged already")
        if self.auditor is not None:
            wrong = self.auditor.check_ack(msg, self.s.states[msg.sender], task)
            if wrong is not None:
                return self._fault(msg.sender, *wrong)
            if msg.picked:
                self.auditor.picked_up(msg.sender)
        self.x.acks[msg.task] = msg
        return self._acks_complete()

    def _acks_complete(self) -> list[Envelope]:
        if len(self.x.acks) < len(self.x.assigned):
            return []
        # book them in assignment order, whatever order they arrived in
        for tid in self.x.assigned:
            ack = self.x.acks[tid]
            task = self.by_id[tid]
            task.min_pickup = ack.min_pickup
            self.s.status[ack.sender] = ack.status
            self.x.events.append(TaskEvent("assigned", tid, ack.sender, ack.min_pickup))
            if ack.picked and task.picked is None:
                task.picked, task.min_task = self.s.tick, ack.min_task
                self.x.events.append(TaskEvent("picked", tid, ack.sender, ack.min_task))
        return self._advance()

    def _plan(self) -> tuple[list[Envelope], bool]:
        """The planners of this tick, in a fresh seeded order (id order for token passing)."""
        s = self.s
        planners = [a for a in sorted(s.live) if s.status[a] != Status.IDLE and s.states[a].remaining == 0]
        if self.policy.negotiates and len(planners) > 1:
            self.streams.planning_order(s.tick).shuffle(planners)
        self.x.order, self.x.turn = planners, 0
        self.phase = Phase.PLANNING
        return self._next_turn()

    def _next_turn(self) -> tuple[list[Envelope], bool]:
        x, s = self.x, self.s
        while x.turn < len(x.order) and x.order[x.turn] not in s.live:
            x.turn += 1  # a planner that stopped loses its turn
        if x.turn >= len(x.order):
            return [], False
        a = x.order[x.turn]
        x.turn += 1
        self._owe(a, 1)  # the Turn itself: the planner counts it too
        return [(a, self._msg(m.Turn, agent=a, index=x.turn - 1, versions=self._versions.of(s.versions).copy(),
                              expect=self._owed.of(s.owed).copy()))], True

    def _turn_over(self) -> list[Envelope]:
        """The next planner's Turn, or the rest of the tick after the last one."""
        out, waiting = self._next_turn()
        return out if waiting else out + self._advance()

    def _on_plan_done(self, msg: m.PlanDone) -> list[Envelope]:
        x, s = self.x, self.s
        if msg.tick != s.tick or x.turn == 0 or x.order[x.turn - 1] != msg.sender or x.done is not None:
            return self._reject(msg, "not the end of the current planning turn")
        if self.auditor is not None and not self.auditor.heard_all(msg):
            x.done = msg  # what it says it sent has not all reached the coordinator yet
            return []
        return self._turn_done(msg)

    def _turn_done(self, msg: m.PlanDone) -> list[Envelope]:
        """Book a finished turn; with the audit, what the turn sent counts as heard, not as said."""
        x, s = self.x, self.s
        x.done = None
        delivered = msg.delivered
        if self.auditor is not None:
            delivered, wrong = self.auditor.sent_by(msg)
            if wrong is not None:
                for dest, n in delivered:  # the next Tick waits for what the agents really got
                    self._owe(dest, n, sender=msg.sender)
                return self._fault(msg.sender, *wrong)
        # the routes the turn committed: the planner's own, its partners' who gave way, the ones it
        # restored; a version of anyone else is a lie that would hold every later Turn up
        could = {msg.sender, *msg.restores, *(n.other for n in msg.negotiations if n.other_yields)}
        for a, v in msg.versions:
            if a in could and a in s.status:
                self._book_version(a, v)
            else:
                self._reject(msg, f"a version of agent {a}, whose route the turn did not commit")
        x.negotiations.extend(msg.negotiations)
        x.restores.extend((msg.sender, j) for j in msg.restores)
        for dest, n in delivered:  # the turn's orders and outcomes the next Tick must wait for
            self._owe(dest, n, sender=msg.sender)
        for case, n in msg.cases.items():
            s.cases[case] = s.cases.get(case, 0) + n
        return self._turn_over()

    def _end_tick(self) -> list[Envelope]:
        s, x = self.s, self.x
        agents = [AgentRecord(a, st.x, st.y, st.heading, st.status, st.task, st.version, st.remaining,
                                st.balance, st.astar_calls)
                  for a, st in sorted(s.states.items())]
        record = TickRecord(s.tick, list(x.order), agents, x.events, x.negotiations, x.restores, x.violations)
        self.records.append(record)
        if self.on_record is not None:
            self.on_record(record)
        return self._next_tick()

    def _next_tick(self) -> list[Envelope]:
        """The next Tick, once the coordinator holds every route the tick committed (the
        interlock below checks them) and, when it audits, every bid it must settle: until then
        the world waits in the ROUTES phase."""
        s = self.s
        if any(s.trajectories[a].version < s.versions.get(a, 0) for a in s.live if a in s.trajectories) or (
                self.auditor is not None and self.auditor.missing_bids(s.live)):
            self.phase = Phase.ROUTES
            return []
        out = []
        if self.auditor is not None:  # the tick's Karma, as the agents settled it
            for f in self.auditor.close_tick(s.tick, s.live):
                if f.agent in s.live:
                    out.extend(self._fault(f.agent, f.reason, f.detail, f.tick, wake=False))
        if s.tick < self.config.ticks and self._interlock():
            s.freeze = True
        if self.journaling:  # the state the next tick starts from, with every route it committed
            x = self.x
            self.entries.append(Entry(self.records[-1], [replace(t) for t in x.delivered],
                                      [replace(t) for t in x.lost], s.copy()))
        return out + self._begin_tick(s.tick + 1)

    def overdue(self) -> list[Envelope]:
        """What the current phase waits for did not come in time (the runtime's watchdog): the
        agents that owe it are stopped where they stand, and the tick goes on. A tick that cannot
        complete is reported, never hung."""
        s, x = self.s, self.x
        if self.phase is Phase.ROUTES:
            return self.routes_overdue()
        if self.phase is Phase.STATES:
            behind = self._routes_behind_states()
            for a in behind:
                log.error("agent %d reported route %d at tick %d, which it never published", a,
                          s.states[a].version, s.tick)
            late = sorted((s.live - set(s.states)) | set(behind))
        elif self.phase is Phase.ACKS:
            late = sorted({self.by_id[t].agent for t in x.assigned if t not in x.acks})
        elif self.phase is Phase.ENDING:
            late = sorted(s.live - set(self.reports))
        elif self.phase is Phase.PLANNING and self.current_planner is not None:
            late = [self.current_planner]
        else:
            return []
        out = []
        for a in late:
            if a in s.live:
                log.error("agent %d owes the %s phase of tick %d an answer that never came; it is stopped", a,
                          self.phase.value, s.tick)
                self.stalls += 1
                out.extend(self.agent_gone(a))
        return out

    def routes_overdue(self) -> list[Envelope]:
        """The routes the ROUTES phase waits for never came: their agents did not commit what their
        negotiations gave them, a fault."""
        s, out = self.s, []
        for a in sorted(s.live):
            traj = s.trajectories.get(a)
            if traj is not None and traj.version < s.versions.get(a, 0):
                out.extend(self._fault(a, "route", f"route {s.versions[a]} was never published", wake=False))
        if self.auditor is not None:
            for planner, partner, rnd in self.auditor.missing_bids(s.live):
                if planner in s.live:
                    out.extend(self._fault(planner, "rule", f"a decision on a bid agent {partner} never sent "
                                                            f"(round {rnd})", wake=False))
            self.auditor.keep_only(s.live)
        return out + (self._next_tick() if self.phase is Phase.ROUTES else [])

    def _interlock(self) -> bool:
        """Whether the committed routes would make two robots meet, swap or run into a stopped one
        in the next step (the coordinator's last safety net; honest routes never do)."""
        s, grid, t = self.s, self.grid, self.s.tick
        now, nxt = {}, {}
        for a in s.live:
            x, y, h = s.poses[a]
            here = grid.cell(x, y)
            now[a] = here
            traj = s.trajectories.get(a)
            k = -1 if traj is None else t - traj.t0  # the action its route takes in the next step
            nxt[a] = grid.move(here, h, traj.actions[k])[0] if 0 <= k < len(traj.actions) else here
        at = {}
        for a, c in nxt.items():
            if c in at or c in s.ghost_cells:
                break
            at[c] = a
        else:
            was = {c: a for a, c in now.items()}
            if not any(was.get(c, a) != a and nxt[was[c]] == now[a] for a, c in nxt.items()):
                return False
        self.interlocks += 1
        log.error("the routes committed for tick %d would make robots meet: everyone holds still", t + 1)
        return True

    _STAGES = {Stage.CLOSE: _close, Stage.TOP_UP: _top_up, Stage.ASSIGN: _assign, Stage.PLAN: _plan}

    # ------------------------------------------------------------------ journal
    def checkpoint(self) -> CoordinatorState:
        """The state a resumed coordinator needs, taken between two ticks."""
        return self.s.copy()

    @classmethod
    def resume(cls, config: SimConfig, run: str, entries: list[Entry], epoch: int,
               audit: bool = False) -> CoordinatorBrain:
        """A brain in the state the journal's last entry left the run in, numbering its messages
        from a fresh epoch; :meth:`resume_tick` then starts the tick after it again."""
        brain = cls(config, run=run, audit=audit)
        brain.seq = epoch * EPOCH_SEQ
        if not entries:
            return brain
        for e in entries:
            brain.records.append(e.record)
            brain.violations.extend(e.record.violations)
            for task in e.delivered:
                brain.completed.setdefault(task.agent, []).append(task)
                brain.by_id[task.id] = task
            for task in e.lost:
                brain.lost.append(task)
                brain.by_id[task.id] = task
        c = entries[-1].checkpoint
        known = set(brain.ids)
        if (c.tick != len(entries) or c.tick > config.ticks or not set(c.live) <= known
                or not set(c.status) <= known or not set(c.states) <= known):
            raise ValueError(f"the journal's checkpoint of tick {c.tick} does not fit its run "
                             f"({config.agents} agents, {config.ticks} ticks)")
        brain.s = c.copy()
        brain.live = brain.s.live
        if brain.auditor is not None:
            brain.auditor.ledger = brain.s.ledger
        brain.by_id.update((task.id, task) for task in brain.s.tasks)
        brain._resend = list(entries[-1].resend)
        brain.phase = Phase.RESUMED
        return brain

    def adopt_routes(self, trajectories) -> None:
        """Routes committed while no coordinator listened (a resumed one asks the agents for them):
        a robot that stops later must block the next cell of the route it really had. An
        auditing coordinator takes them once the states of the tick it runs again are checked:
        those answer the routes of the journal's checkpoint."""
        if self.auditor is not None and self.phase is Phase.RESUMED:
            self._adopted = list(trajectories)
            return
        s = self.s
        for msg in trajectories:
            known = s.trajectories.get(msg.agent)
            if type(msg) is m.Trajectory and msg.agent in s.live and (known is None or msg.version > known.version):
                s.trajectories[msg.agent] = msg
                self._book_version(msg.agent, msg.version)

    def resume_tick(self) -> list[Envelope]:
        """Start the run again where the journal ends: the Start if no tick was finished, else the
        tick after the last finished one (agents answer what they already answered as before)."""
        if self.auditor is not None:
            self.auditor.unheard = self.s.tick + 1
        if self.phase is not Phase.RESUMED:
            return self.start()
        again = []
        for dest, msg in self._resend:  # agents tell a repeat from its key, not its number
            self.seq += 1
            again.append((dest, msgspec.structs.replace(msg, seq=self.seq)))
        return again + self._begin_tick(self.s.tick + 1)

    def take_entries(self, out: list[Envelope]) -> list[Entry]:
        """The journal entries finished since the last call, for writing before ``out`` is sent;
        the last one keeps the orders of ``out`` that precede its next Tick (or End)."""
        entries, self.entries = self.entries, []
        k = next((i for i, (_, msg) in enumerate(out) if type(msg) in (m.Tick, m.End)), len(out))
        if entries and k:
            entries[-1] = msgspec.structs.replace(entries[-1], resend=list(out[:k]))
        return entries

    def freeze_before(self, out: list[Envelope]) -> list[Envelope]:
        """``out`` with a Freeze put before its Tick if an agent stopped since the last one:
        nobody moves until everyone has planned around the stopped robot."""
        if not self.s.freeze:
            return out
        for k, (_dest, msg) in enumerate(out):
            if type(msg) is m.Tick:
                self.s.freeze = False
                return out[:k] + [(ALL, self._msg(m.Freeze))] + out[k:]
        return out

    # ------------------------------------------------------------------ faults
    def _fault(self, aid: int, reason: str, detail: str, tick: int | None = None, wake: bool = True,
               taken: set[int] | None = None) -> list[Envelope]:
        """An agent said what the books contradict: recorded, and handled like a stopped agent."""
        fault = Fault(aid, self.s.tick if tick is None else tick, reason, detail)
        self.faults.append(fault)
        log.error("agent %d contradicts the books at tick %d (%s): %s; it is taken out", aid, fault.tick, reason,
                  detail)
        return self.agent_gone(aid, wake=wake, taken=taken)

    def agent_gone(self, aid: int, wake: bool = True, taken: set[int] | None = None) -> list[Envelope]:
        """An agent stopped for good (crash, kill, lost link, or a turn that never ended).

        Its last reported cell and the next cell of its committed route become obstacles for
        everyone; a task it was driving to goes back to the pool, one it carried is lost; the
        barriers stop waiting for it, and at the next tick everybody holds still and replans.
        """
        if aid not in self.s.live or self.phase in (Phase.NEW, Phase.DONE):
            return []
        self.s.live.discard(aid)
        if self.phase is Phase.ENDING:  # nothing moves any more: just stop waiting for its report
            return self._finish() if self.s.live <= set(self.reports) else []
        cells = self._block_cells_of(aid, taken)
        out = self._release_tasks_of(aid)
        self.s.freeze = True
        log.warning("agent %d stopped at tick %d; cells %s blocked", aid, self.s.tick,
                    [self.grid.xy(c) for c in cells])
        out.insert(0, (ALL, self._msg(m.Gone, agent=aid, cells=[self.grid.xy(c) for c in cells])))
        return out + self._stop_waiting_for(aid) if wake else out

    def _block_cells_of(self, aid: int, taken: set[int] | None = None) -> list[int]:
        """The stopped agent's last cell and the next cell of its route, now obstacles (but a
        cell another robot stands on: ``taken``, by default the last poses)."""
        s, grid = self.s, self.grid
        last = s.states.get(aid)
        x, y, _ = (last.x, last.y, last.heading) if last is not None else s.poses[aid]
        seen = last.tick if last is not None else s.pose_tick
        cells = [grid.cell(x, y)]
        traj = s.trajectories.get(aid)
        if traj is not None:
            tr = Trajectory.build(grid, aid, traj.version, traj.t0, grid.cell(traj.x, traj.y), traj.heading,
                                  traj.actions)
            k = tr.offset(seen)
            if k + 1 < len(tr.cells) and tr.cells[k + 1] not in cells:
                cells.append(tr.cells[k + 1])
        if taken is None:
            taken = {grid.cell(p[0], p[1]) for a, p in s.poses.items() if a in s.live}
        cells = [c for c in cells if c not in taken or c == cells[0]]
        for c in cells:
            s.ghost_cells[c] = aid
        return cells

    def _release_tasks_of(self, aid: int) -> list[Envelope]:
        """Its task back to the pool (or lost, if carried); tasks on blocked cells cancelled."""
        s, out = self.s, []
        for task in list(s.tasks):
            if task.agent != aid:
                continue
            if task.picked is None:
                task.agent, task.assigned, task.min_pickup = None, None, 0
                self.x.events.append(TaskEvent("returned", task.id, aid))
            else:
                self._drop(task)
        # tasks whose pickup or delivery a stopped robot now blocks can never be done
        for task in list(s.tasks):
            if task.pickup in s.ghost_cells or task.delivery in s.ghost_cells:
                holder = task.agent
                self._drop(task)
                if holder is not None and holder in s.live:
                    s.status[holder] = Status.IDLE
                    out.append(self._send(holder, m.Release, agent=holder, task=task.id))
        return out

    def _stop_waiting_for(self, aid: int) -> list[Envelope]:
        """Whatever the phase was waiting for from the stopped agent is no longer awaited."""
        x = self.x
        if self.phase is Phase.STATES:
            return self._states_complete()
        if self.phase is Phase.ACKS:
            # its task went back to the pool: stop waiting for its acknowledgement
            x.assigned = [t for t in x.assigned if self.by_id[t].agent in self.s.live]
            x.acks = {t: a for t, a in x.acks.items() if t in x.assigned}
            return self._acks_complete()
        if self.phase is Phase.PLANNING and x.turn > 0 and x.order[x.turn - 1] == aid:
            x.done = None  # what it sent reached the others (their counts are at least the Tick's)
            return self._turn_over()
        if self.phase is Phase.ROUTES:
            return self._next_tick()
        if self._all_started():
            return self._begin_tick(1)
        return []

    def _drop(self, task: TaskRecord) -> None:
        """Take a task out of the pool for good: lost if it was carried, else cancelled."""
        self.s.tasks.remove(task)
        task.lost = task.picked is not None
        if task.lost:
            self.lost.append(task)
            self.x.lost.append(task)
        self.x.events.append(TaskEvent("lost" if task.lost else "cancelled", task.id, task.agent))

    # ------------------------------------------------------------------ the end
    def _on_report(self, msg: m.Report) -> list[Envelope]:
        if msg.sender not in self.s.status:
            return self._reject(msg, "from an agent that is not in the run")
        if self.auditor is not None:
            wrong = self.auditor.check_balance(msg.sender, msg.balance)
            if wrong is None and msg.astar_calls < self.s.last_calls.get(msg.sender, 0):
                wrong = ("report", f"{msg.astar_calls} A* calls after {self.s.last_calls[msg.sender]}")
            if wrong is not None:
                return self._fault(msg.sender, *wrong)
        self.reports[msg.sender] = msg
        if self.s.live <= set(self.reports):
            return self._finish()
        return []

    def _finish(self) -> list[Envelope]:
        """Close the books; the Finished message lets the agents leave."""
        s = self.s
        calls = sum(r.astar_calls for r in self.reports.values()) + sum(
            s.last_calls.get(a, 0) for a in self.ids if a not in self.reports)
        holders = []
        for task in s.tasks:
            if task.agent is None:
                continue
            trip = task.min_task if task.picked is not None else min(
                min_time(self.grid, task.pickup, h, task.delivery) for h in range(4))
            holders.append((task.agent, s.tick - task.assigned, task.min_pickup + trip))
        self.result = RunResult(
            config=self.config,
            metrics=run_metrics(self.completed, calls, v1_task_time=self.order.task_time_from_spawn),
            # (with the audit every reported balance is the ledger's: a Report that is not is a fault;
            # an agent that did not report has the ledger's balance, else its last State's)
            karma_balances=[self.reports[a].balance if a in self.reports else
                            self.auditor.ledger[a] if self.auditor is not None else
                            (s.states[a].balance if a in s.states else self.config.initial_karma)
                            for a in self.ids],
            negotiation_cases=dict(s.cases),
            violations=list(self.violations),
            starving=starving(self.grid, s.tick, holders),
            stuck=[{"agent": a, "since": since, "until": None if until < 0 else until} for a, since, until in s.stuck],
            records=self.records,
            completed=self.completed,
            lost_tasks=len(self.lost),
            rejected=dict(self.rejected),
            faults=[{"agent": f.agent, "tick": f.tick, "reason": f.reason, "detail": f.detail} for f in self.faults],
            interlocks=self.interlocks,
            departures={"stopped agents": len(self.ids) - len(s.live) - len(self.faults), "faults": len(self.faults),
                        "interlocks": self.interlocks, "stalls": self.stalls,
                        "rejected messages": sum(self.rejected.values())},
        )
        self.phase = Phase.DONE
        return [(ALL, self._msg(m.Finished))]

    _HANDLERS = {
        m.Trajectory: _on_trajectory,
        m.State: _on_state,
        m.AssignAck: _on_ack,
        m.PlanDone: _on_plan_done,
        m.Report: _on_report,
    }
    #: the phases in which a kind is expected (a kind not listed is taken in any phase)
    _PHASES = {
        m.State: (Phase.STATES,),
        m.AssignAck: (Phase.ACKS,),
        m.PlanDone: (Phase.PLANNING,),
        m.Report: (Phase.ENDING,),
    }
    #: what agents say to each other: the coordinator overhears it (over processes, to audit it)
    _OVERHEARD = frozenset({m.Levy, m.Offer, m.Bid, m.Decision, m.Restore})
