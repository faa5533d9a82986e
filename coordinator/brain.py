"""The coordinator brain: the clock, the task pool and the assignment (DESIGN.md layer 3).

It never plans a path and never decides a negotiation. It hands out planning turns one at a
time, books deliveries, checks safety and keeps the per-tick event record.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field, replace

import msgspec

from coordinator.journal import EPOCH_SEQ, Checkpoint, Entry
from engine.assignment import Candidate, OpenTask, assign
from engine.astar import min_time
from engine.config import Layout, SimConfig
from engine.grid import grid_of
from engine.metrics import run_metrics
from engine.reservations import Trajectory
from engine.safety import Violation, check_tick, starving
from engine.streams import make_streams
from engine.tasks import TaskRecord, spawn_agents, spawn_task
from engine.types import Status
from protocol import messages as m

log = logging.getLogger(__name__)

ALL = -1
Envelope = tuple[int, m.Message]


@dataclass
class RunResult:
    """Everything a run produced."""

    config: SimConfig
    metrics: dict[str, float]
    karma_balances: list[float]
    negotiation_cases: dict[str, int]
    violations: list[m.ViolationRecord]
    starving: list[int]
    records: list[m.TickRecord] = field(default_factory=list)
    lost_tasks: int = 0
    wall_seconds: float = 0.0
    message_counts: dict[str, int] = field(default_factory=dict)
    #: completed tasks per agent, in the order agents first delivered (the metrics' order)
    completed: dict[int, list] = field(default_factory=dict)

    def row(self) -> dict:
        """The reference's per-run row: metrics plus balances and case counts."""
        out = dict(self.metrics)
        out["astar_calls"] = int(self.metrics["A* Calls"])
        out["karma_balances"] = list(self.karma_balances)
        out["negotiation_cases"] = dict(self.negotiation_cases)
        out["violations"] = len(self.violations)
        out["starving_agents"] = list(self.starving)
        return out


class CoordinatorBrain:
    """Lockstep clock and task service of one run."""

    def __init__(self, config: SimConfig, run: str = "", streams=None,
                 layout: Layout | None = None) -> None:
        if layout is not None:
            layout.validate(config)
        self.config = config
        self.layout = layout
        self.run = run
        self.grid = grid_of(config.size)
        self.streams = streams if streams is not None else make_streams(config.streams, config.seed)
        self.ids = list(range(1, config.agents + 1))
        self.live: set[int] = set(self.ids)  # agents still in the run
        self.ghost_cells: dict[int, int] = {}  # cell -> the stopped agent blocking it
        self.trajectories: dict[int, m.Trajectory] = {}  # latest committed, for a stopped agent's next cell
        self._freeze = False
        self._pose_tick = 0
        #: fault injection for the in-process simulator: {tick: [agent, ...]} stop for good
        #: just before that tick begins (as a process killed between two ticks)
        self.scheduled_stops: dict[int, list[int]] = {}
        self.tick = 0
        self.seq = 0
        self.phase = "new"
        self.tasks: list[TaskRecord] = []
        self.completed: dict[int, list[TaskRecord]] = {}
        self.by_id: dict[int, TaskRecord] = {}
        self._last_task_id = 0
        self.states: dict[int, m.State] = {}
        self.status: dict[int, int] = {}
        self.poses: dict[int, tuple[int, int, int]] = {}
        self.versions: dict[int, int] = {}
        self.reports: dict[int, m.Report] = {}
        self.cases: Counter[str] = Counter()
        self.lost: list[TaskRecord] = []
        self._last_calls: dict[int, int] = {}
        self.violations: list[m.ViolationRecord] = []
        self.records: list[m.TickRecord] = []
        self.result: RunResult | None = None
        self.on_record = None  # called with each finished tick's event record
        self._task_rng = None
        self._assigned: list[int] = []  # tasks handed out this tick, awaiting their AssignAcks
        self._acks: dict[int, m.AssignAck] = {}
        self._order: list[int] = []
        self._turn = 0
        self._events: list[m.TaskEvent] = []
        self._negotiations: list[m.NegotiationRecord] = []
        self._restores: list[tuple[int, int]] = []
        self._tick_violations: list[m.ViolationRecord] = []
        self._owed: Counter[int] = Counter()  # messages each agent must get before the next Tick
        #: journaling (the process runtime): each finished tick's entry waits here to be written
        self.journaling = False
        self.entries: list[Entry] = []
        self._tick_delivered: list[TaskRecord] = []
        self._tick_lost: list[TaskRecord] = []
        self._resend: list[Envelope] = []

    def _msg(self, cls, **kw) -> m.Message:
        self.seq += 1
        return cls(run=self.run, tick=self.tick, sender=m.COORDINATOR, seq=self.seq, **kw)

    @property
    def current_planner(self) -> int | None:
        """The agent whose planning turn is under way, if any."""
        if self.phase == "planning" and 0 < self._turn <= len(self._order):
            return self._order[self._turn - 1]
        return None

    @property
    def done(self) -> bool:
        """Whether the run has ended and its result is available."""
        return self.result is not None

    # ------------------------------------------------------------------ set-up
    def start(self) -> list[Envelope]:
        """Spawn agents and the initial tasks; announce the run."""
        cfg = self.config
        if self.layout is not None:
            spawned = [(self.grid.cell(x, y), h) for x, y, h in self.layout.agents]
        else:
            spawned = spawn_agents(self.grid, cfg.agents, self.streams.agent_spawn())
        poses = []
        for aid, (cell, heading) in zip(self.ids, spawned):
            x, y = self.grid.xy(cell)
            poses.append(m.AgentPose(aid, x, y, heading))
            self.poses[aid] = (x, y, heading)
            self.status[aid] = Status.IDLE
        if self.layout is not None:
            for a, b in self.layout.tasks:
                self._add_task(self.grid.cell(*a), self.grid.cell(*b), 0)
        elif cfg.loop == "benchmark":
            # n calls at t = 0; a failed call does not stop the later ones (MODEL.md §4)
            for _ in range(cfg.agents):
                self._spawn_task(0)
        self.phase = "starting"
        return [(ALL, self._msg(m.Start, config=cfg.to_dict(), poses=poses))]

    def _spawn_task(self, t: int) -> bool:
        if self._task_rng is None:
            self._task_rng = self.streams.task_spawn(t)
        blocked = {self.grid.cell(x, y) for a, (x, y, _) in self.poses.items() if a in self.live}
        blocked.update(self.ghost_cells)
        for task in self.tasks:
            blocked.add(task.pickup)
            blocked.add(task.delivery)
        cells = spawn_task(self.grid, blocked, self._task_rng)
        if cells is None:
            return False
        self._add_task(cells[0], cells[1], t)
        return True

    def _add_task(self, pickup: int, delivery: int, t: int) -> None:
        # Unique for the whole run (the reference reuses ids after delivery; nothing reads them,
        # so unique ids change no result and keep messages unambiguous).
        self._last_task_id += 1
        tid = self._last_task_id
        rec = TaskRecord(tid, pickup, delivery, t)
        self.tasks.append(rec)
        self.by_id[tid] = rec
        self._events.append(m.TaskEvent("spawned", tid, None, pickup, delivery))

    # ------------------------------------------------------------------ dispatch
    def _to(self, dest: int, cls, **kw) -> Envelope:
        """A message to one agent, counted for the next Tick's ``expect``."""
        self._owed[dest] += 1
        return dest, self._msg(cls, **kw)

    def handle(self, msg: m.Message) -> list[Envelope]:
        """React to one message; returns the messages to send."""
        kind = type(msg)
        if kind is m.Trajectory:
            if msg.agent in self.live and msg.version > self.versions.get(msg.agent, 0):
                self.versions[msg.agent] = msg.version
                self.trajectories[msg.agent] = msg
            if self._all_started():
                return self._begin_tick(1)
            return []
        if kind is m.State:
            return self._on_state(msg)
        if kind is m.AssignAck:
            return self._on_ack(msg)
        if kind is m.PlanDone:
            return self._on_plan_done(msg)
        if kind is m.Report:
            return self._on_report(msg)
        return []

    def _all_started(self) -> bool:
        """Whether the run is starting and every agent still in it has published its start pose."""
        return self.phase == "starting" and self.live <= set(self.versions)

    def _begin_tick(self, t: int) -> list[Envelope]:
        if t > self.config.ticks:
            self.phase = "ending"
            self.tick = t - 1
            return [(ALL, self._msg(m.End, expect=self._take_owed()))]
        self.tick = t
        self.phase = "states"
        self.states = {}
        self._task_rng = None
        if t > 1 or self.config.loop != "benchmark":
            self._events = []
        self._negotiations, self._restores, self._tick_violations = [], [], []
        self._tick_delivered, self._tick_lost = [], []
        expect = self._take_owed()
        out = []
        for aid in self.scheduled_stops.pop(t, []):
            out.extend(self.agent_gone(aid))
        out.append((ALL, self._msg(m.Tick, expect=expect)))
        return self.freeze_before(out)

    def _take_owed(self) -> list[tuple[int, int]]:
        """What each agent must have received before the next Tick or End; starts a new count."""
        expect = sorted(self._owed.items())
        self._owed = Counter()
        return expect

    def _on_state(self, msg: m.State) -> list[Envelope]:
        if self.phase != "states" or msg.tick != self.tick or msg.sender not in self.live:
            return []
        self.states[msg.sender] = msg
        return self._states_complete()

    def _states_complete(self) -> list[Envelope]:
        if not self.live <= set(self.states):
            return []
        return self._after_states()

    # ------------------------------------------------------------------ one tick
    def _after_states(self) -> list[Envelope]:
        t, grid = self.tick, self.grid
        self.states = {a: s for a, s in self.states.items() if a in self.live}
        now = {a: (s.x, s.y, s.heading) for a, s in self.states.items()}
        found = check_tick(grid.size, t, {a: p for a, p in self.poses.items() if a in self.live}, now)
        for a, (x, y, _) in sorted(now.items()):
            blocker = self.ghost_cells.get(grid.cell(x, y)) if grid.in_bounds(x, y) else None
            if blocker is not None:  # ran into a stopped robot
                found.append(Violation(t, "vertex", (blocker, a), (x, y)))
        for v in found:
            x, y = v.cell if v.cell else (-1, -1)
            rec = m.ViolationRecord(v.kind, list(v.agents), x, y)
            self._tick_violations.append(rec)
            self.violations.append(rec)
            log.warning("safety violation: %s", v.describe())
        self.poses.update(now)
        self._pose_tick = t
        for a in sorted(self.live):
            s = self.states[a]
            self.status[a] = s.status
            self._last_calls[a] = s.astar_calls
            if s.picked is not None:
                rec = self.by_id.get(s.picked)
                if rec is not None and rec.picked is None:
                    rec.picked, rec.min_task = t, s.min_task
                    self._events.append(m.TaskEvent("picked", rec.id, a, s.min_task))
        if self.config.step_order == "v1":
            # the paper's original order: plan first; top up, assign and close afterwards
            return self._start_planning()
        out = self._close()
        self._top_up()
        return out + self._assign_phase()

    def _close(self) -> list[Envelope]:
        """Book the deliveries, in task-list order, and release their agents."""
        out = []
        finished = [task for task in self.tasks if task.agent is not None
                    and self.states[task.agent].at_delivery and self.states[task.agent].task == task.id]
        for task in finished:
            task.completed = self.tick
            self.tasks.remove(task)
            self.completed.setdefault(task.agent, []).append(task)
            self._tick_delivered.append(task)
            self.status[task.agent] = Status.IDLE
            self._events.append(m.TaskEvent("delivered", task.id, task.agent))
            out.append(self._to(task.agent, m.Release, agent=task.agent, task=task.id))
        return out

    def _top_up(self) -> None:
        """Spawn tasks until the pool is full, or until no task fits."""
        if self.layout is not None and not self.layout.spawn_tasks:
            return
        while self._pool_short():
            if not self._spawn_task(self.tick):
                break

    def _pool_short(self) -> bool:
        """v2 keeps ceil(n/2) unassigned spare tasks; v1 keeps n tasks in all."""
        n = len(self.ids)
        if self.config.step_order == "v1":
            return len(self.tasks) < n
        return sum(1 for task in self.tasks if task.agent is None) < (n + 1) // 2

    def _assign_phase(self) -> list[Envelope]:
        """Hand out tasks; the tick goes on once every AssignAck is in."""
        out = self._assign()
        if not self._assigned:
            return out + self._after_assignment()
        self.phase = "acks"
        return out

    def _after_assignment(self) -> list[Envelope]:
        if self.config.step_order == "v1":
            return self._close() + self._end_tick()
        return self._start_planning()

    def _assign(self) -> list[Envelope]:
        t = self.tick
        self._assigned = []
        cands = []
        for a in sorted(self.live):
            st = self.status[a]
            if st == Status.IDLE or st == Status.CARRY:
                s = self.states[a]
                delivery = self.by_id[s.task].delivery if st == Status.CARRY else None
                cands.append(Candidate(a, st, self.grid.cell(s.x, s.y), s.heading, s.remaining, delivery))
        open_tasks = [OpenTask(task.id, task.pickup, task.spawned) for task in self.tasks if task.agent is None]
        if not cands or not open_tasks:
            return []
        # a shuffle of one candidate draws nothing: no generator is needed for it
        shuffle = self.streams.assignment(t) if len(cands) > 1 else None
        pairs = assign(self.grid, cands, open_tasks, t, self.config.alpha, shuffle)
        out = []
        for a, tid in pairs:
            task = self.by_id[tid]
            task.agent, task.assigned = a, t
            self.status[a] = Status.PICKUP
            px, py = self.grid.xy(task.pickup)
            dx, dy = self.grid.xy(task.delivery)
            out.append(self._to(a, m.Assign, agent=a, task=tid, pickup_x=px, pickup_y=py,
                                delivery_x=dx, delivery_y=dy))
        self._assigned = [tid for _, tid in pairs]
        self._acks = {}
        return out

    def _on_ack(self, msg: m.AssignAck) -> list[Envelope]:
        if self.phase != "acks" or msg.tick != self.tick:
            return []
        task = self.by_id.get(msg.task)
        if task is None or task.agent != msg.sender or msg.task in self._acks:
            return []
        self._acks[msg.task] = msg
        if len(self._acks) < len(self._assigned):
            return []
        return self._acks_complete()

    def _acks_complete(self) -> list[Envelope]:
        # book them in assignment order, whatever order they arrived in
        for tid in self._assigned:
            ack = self._acks[tid]
            task = self.by_id[tid]
            task.min_pickup = ack.min_pickup
            self.status[ack.sender] = ack.status
            self._events.append(m.TaskEvent("assigned", tid, ack.sender, ack.min_pickup))
            if ack.picked and task.picked is None:
                task.picked, task.min_task = self.tick, ack.min_task
                self._events.append(m.TaskEvent("picked", tid, ack.sender, ack.min_task))
        return self._after_assignment()

    def _start_planning(self) -> list[Envelope]:
        planners = [a for a in sorted(self.live)
                    if self.status[a] != Status.IDLE and self.states[a].remaining == 0]
        if self.config.negotiates and len(planners) > 1:
            self.streams.planning_order(self.tick).shuffle(planners)
        self._order = planners
        self._turn = 0
        self.phase = "planning"
        return self._next_turn()

    def _next_turn(self) -> list[Envelope]:
        while self._turn < len(self._order) and self._order[self._turn] not in self.live:
            self._turn += 1  # a planner that stopped loses its turn
        if self._turn < len(self._order):
            a = self._order[self._turn]
            self._turn += 1
            versions = sorted(self.versions.items())
            self._owed[a] += 1  # the Turn itself: the planner counts it too
            return [(a, self._msg(m.Turn, agent=a, index=self._turn - 1, versions=versions,
                                  expect=sorted(self._owed.items())))]
        if self.config.step_order == "v1":
            self._top_up()
            return self._assign_phase()
        return self._end_tick()

    def _on_plan_done(self, msg: m.PlanDone) -> list[Envelope]:
        if self.phase != "planning" or msg.tick != self.tick:
            return []
        if self._turn == 0 or self._order[self._turn - 1] != msg.sender:
            return []
        for a, v in msg.versions:
            if a in self.status and v > self.versions.get(a, 0):
                self.versions[a] = v
        self._negotiations.extend(msg.negotiations)
        self._restores.extend((msg.sender, j) for j in msg.restores)
        for n in msg.negotiations:
            self._owed[n.other] += 1  # its Decision
        for j in msg.restores:
            self._owed[j] += 1
        if msg.levies:
            for a in self.live:
                if a != msg.sender:
                    self._owed[a] += msg.levies
        self.cases.update(msg.cases)
        return self._next_turn()

    def _end_tick(self) -> list[Envelope]:
        agents = [m.AgentRecord(a, s.x, s.y, s.heading, s.status, s.task, s.version, s.remaining,
                                s.balance, s.astar_calls)
                  for a, s in sorted(self.states.items())]
        record = m.TickRecord(self.tick, list(self._order), agents, self._events,
                              self._negotiations, self._restores, self._tick_violations)
        self.records.append(record)
        if self.on_record is not None:
            self.on_record(record)
        if self.journaling:
            self.entries.append(Entry(record, [replace(t) for t in self._tick_delivered],
                                      [replace(t) for t in self._tick_lost], self.checkpoint()))
        return self._begin_tick(self.tick + 1)

    # ------------------------------------------------------------------ journal
    def checkpoint(self) -> Checkpoint:
        """The state a resumed coordinator needs, taken between two ticks."""
        return Checkpoint(
            tick=self.tick, live=sorted(self.live), ghost_cells=dict(self.ghost_cells),
            trajectories=[self.trajectories[a] for a in sorted(self.trajectories)],
            freeze=self._freeze, pose_tick=self._pose_tick, last_task_id=self._last_task_id,
            tasks=[replace(task) for task in self.tasks], states=[self.states[a] for a in sorted(self.states)],
            status=dict(self.status), poses=dict(self.poses), versions=dict(self.versions),
            cases=dict(self.cases), last_calls=dict(self._last_calls), owed=dict(self._owed))

    @classmethod
    def resume(cls, config: SimConfig, run: str, entries: list[Entry], epoch: int) -> CoordinatorBrain:
        """A brain in the state the journal's last entry left the run in, numbering its messages
        from a fresh epoch; :meth:`resume_tick` then starts the tick after it again."""
        brain = cls(config, run=run)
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
                or not set(c.status) <= known or any(s.sender not in known for s in c.states)):
            raise ValueError(f"the journal's checkpoint of tick {c.tick} does not fit its run "
                             f"({config.agents} agents, {config.ticks} ticks)")
        brain.tick = c.tick
        brain.live = set(c.live)
        brain.ghost_cells = dict(c.ghost_cells)
        brain.trajectories = {tr.agent: tr for tr in c.trajectories}
        brain._freeze = c.freeze
        brain._pose_tick = c.pose_tick
        brain._last_task_id = c.last_task_id
        brain.tasks = list(c.tasks)
        brain.by_id.update((task.id, task) for task in c.tasks)
        brain.states = {s.sender: s for s in c.states}
        brain.status = dict(c.status)
        brain.poses = {a: tuple(p) for a, p in c.poses.items()}
        brain.versions = dict(c.versions)
        brain.cases = Counter(c.cases)
        brain._last_calls = dict(c.last_calls)
        brain._owed = Counter(c.owed)
        brain._resend = list(entries[-1].resend)
        brain.phase = "resumed"
        return brain

    def resume_tick(self) -> list[Envelope]:
        """Start the run again where the journal ends: the Start if no tick was finished, else the
        tick after the last finished one (agents answer what they already answered as before)."""
        if self.phase != "resumed":
            return self.start()
        again = []
        for dest, msg in self._resend:  # agents tell a repeat from its key, not its number
            self.seq += 1
            again.append((dest, msgspec.structs.replace(msg, seq=self.seq)))
        return again + self._begin_tick(self.tick + 1)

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
        if not self._freeze:
            return out
        for k, (_dest, msg) in enumerate(out):
            if type(msg) is m.Tick:
                self._freeze = False
                return out[:k] + [(ALL, self._msg(m.Freeze))] + out[k:]
        return out

    # ------------------------------------------------------------------ faults
    def agent_gone(self, aid: int) -> list[Envelope]:
        """An agent stopped for good (crash, kill, lost link, or a turn that never ended).

        Its last reported cell and the next cell of its committed route become obstacles for
        everyone; a task it was driving to goes back to the pool, one it carried is lost; the
        barriers stop waiting for it, and at the next tick everybody holds still and replans.
        """
        if aid not in self.live or self.phase in ("new", "done"):
            return []
        if self.phase == "ending":  # nothing moves any more: just stop waiting for its report
            self.live.discard(aid)
            if self.live <= set(self.reports):
                return self._finish()
            return []
        self.live.discard(aid)
        grid = self.grid
        last = self.states.get(aid)
        x, y, _ = (last.x, last.y, last.heading) if last is not None else self.poses[aid]
        seen = last.tick if last is not None else self._pose_tick
        cells = [grid.cell(x, y)]
        traj = self.trajectories.get(aid)
        if traj is not None:
            tr = Trajectory.build(grid, aid, traj.version, traj.t0, grid.cell(traj.x, traj.y), traj.heading,
                                  traj.actions)
            k = tr.offset(seen)
            if k + 1 < len(tr.cells) and tr.cells[k + 1] not in cells:
                cells.append(tr.cells[k + 1])
        taken = {grid.cell(p[0], p[1]) for a, p in self.poses.items() if a in self.live}
        cells = [c for c in cells if c not in taken or c == cells[0]]
        for c in cells:
            self.ghost_cells[c] = aid
        for task in list(self.tasks):
            if task.agent != aid:
                continue
            if task.picked is None:
                task.agent, task.assigned, task.min_pickup = None, None, 0
                self._events.append(m.TaskEvent("returned", task.id, aid))
            else:
                self._drop(task)
        out: list[Envelope] = []
        # tasks whose pickup or delivery a stopped robot now blocks can never be done
        for task in list(self.tasks):
            if task.pickup in self.ghost_cells or task.delivery in self.ghost_cells:
                holder = task.agent
                self._drop(task)
                if holder is not None and holder in self.live:
                    self.status[holder] = Status.IDLE
                    out.append(self._to(holder, m.Release, agent=holder, task=task.id))
        self._freeze = True
        log.warning("agent %d stopped at tick %d; cells %s blocked", aid, self.tick,
                    [grid.xy(c) for c in cells])
        out.insert(0, (ALL, self._msg(m.Gone, agent=aid, cells=[grid.xy(c) for c in cells])))
        # release whatever was waiting for it
        if self.phase == "states":
            out.extend(self._states_complete())
        elif self.phase == "acks":
            # its task went back to the pool above: stop waiting for its acknowledgement
            self._assigned = [t for t in self._assigned if self.by_id[t].agent in self.live]
            self._acks = {t: a for t, a in self._acks.items() if t in self._assigned}
            if len(self._acks) >= len(self._assigned):
                out.extend(self._acks_complete())
        elif self.phase == "planning" and self._turn > 0 and self._order[self._turn - 1] == aid:
            out.extend(self._next_turn())
        elif self._all_started():
            out.extend(self._begin_tick(1))
        return out

    def _drop(self, task: TaskRecord) -> None:
        """Take a task out of the pool for good: lost if it was carried, else cancelled."""
        self.tasks.remove(task)
        task.lost = task.picked is not None
        if task.lost:
            self.lost.append(task)
            self._tick_lost.append(task)
        self._events.append(m.TaskEvent("lost" if task.lost else "cancelled", task.id, task.agent))

    # ------------------------------------------------------------------ the end
    def _on_report(self, msg: m.Report) -> list[Envelope]:
        if self.phase != "ending" or msg.sender not in self.status:
            return []
        self.reports[msg.sender] = msg
        if self.live <= set(self.reports):
            return self._finish()
        return []

    def _finish(self) -> list[Envelope]:
        """Close the books; the Finished message lets the agents leave."""
        calls = sum(r.astar_calls for r in self.reports.values()) + sum(
            self._last_calls.get(a, 0) for a in self.ids if a not in self.reports)
        holders = []
        for task in self.tasks:
            if task.agent is None:
                continue
            trip = task.min_task if task.picked is not None else min(
                min_time(self.grid, task.pickup, h, task.delivery) for h in range(4))
            holders.append((task.agent, self.tick - task.assigned, task.min_pickup + trip))
        self.result = RunResult(
            config=self.config,
            metrics=run_metrics(self.completed, calls, v1_task_time=self.config.step_order == "v1"),
            karma_balances=[self.reports[a].balance if a in self.reports else
                            (self.states[a].balance if a in self.states else self.config.initial_karma)
                            for a in self.ids],
            negotiation_cases=dict(self.cases),
            violations=list(self.violations),
            starving=starving(self.grid, self.tick, holders),
            records=self.records,
            completed=self.completed,
            lost_tasks=len(self.lost),
        )
        self.phase = "done"
        return [(ALL, self._msg(m.Finished))]
