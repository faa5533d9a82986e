"""The coordinator's task desk: where robots start, which tasks appear, who gets which, and how
far each robot has come on its way (DESIGN.md layer 3, "the task pool and the assignment").

The desk spawns tasks (or, lifelong, draws goals), keeps the pool full, runs the assignment
within the shelf cap and hands tasks out; it books pickups, acknowledgements and deliveries.
It never decides when a tick goes on: it says what to send, and the brain's phase machine
waits for the answers.
"""

from __future__ import annotations

import logging

from karma_dmapf.coordinator.audit import Auditor
from karma_dmapf.coordinator.outbox import Outbox
from karma_dmapf.coordinator.state import CoordinatorState, RunBooks, TickScratch
from karma_dmapf.engine.assignment import Candidate, OpenTask, assign
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.results import TaskEvent
from karma_dmapf.engine.search import min_time
from karma_dmapf.engine.steps import StepOrder
from karma_dmapf.engine.tasks import TaskRecord, spawn_agents, spawn_task
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.engine.types import Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import Envelope

log = logging.getLogger(__name__)


class TaskDesk:
    """The task pool of one run and the robots' part in it."""

    def __init__(self, config: SimConfig, layout: Layout | None, grid: Grid, traffic: Traffic, order: StepOrder,
                 streams, state: CoordinatorState, this_tick: TickScratch, books: RunBooks, outbox: Outbox,
                 auditor: Auditor | None) -> None:
        self.config, self.layout, self.grid, self.order, self.streams = config, layout, grid, order, streams
        self.traffic = traffic  # the right of way and the shelf cap
        self.ids = list(range(1, config.agents + 1))
        self.state, self.this_tick, self.books, self.outbox, self.auditor = state, this_tick, books, outbox, auditor
        #: lifelong goals from outside: agent -> goal cell (None: draw them; see sim/fleet.py)
        self.goal_source = None

    # ------------------------------------------------------------------ set-up
    def place(self) -> list[m.AgentPose]:
        """Put the robots on their start cells and the initial tasks in the pool."""
        cfg, state = self.config, self.state
        if self.layout is not None:
            spawned = [(self.grid.cell(x, y), h) for x, y, h in self.layout.agents]
        else:
            spawned = spawn_agents(self.grid, cfg.agents, self.streams.agent_spawn(), self.traffic.shelf_cap,
                                   self.traffic.shelf_area(self.grid.map))
        poses = []
        for aid, (cell, heading) in zip(self.ids, spawned):
            x, y = self.grid.xy(cell)
            poses.append(m.AgentPose(aid, x, y, heading))
            state.poses[aid] = (x, y, heading)
            state.status[aid] = Status.IDLE
        if self.layout is not None:
            for a, b in self.layout.tasks:
                self._add_task(self.grid.cell(*a), self.grid.cell(*b), 0)
        elif cfg.loop == "benchmark" and cfg.tasks == "delivery":
            # n calls at t = 0; a failed call does not stop the later ones (MODEL.md §4)
            for _ in range(cfg.agents):
                self._spawn_task(0)
        return poses

    def _spawn_task(self, t: int) -> bool:
        state, this_tick = self.state, self.this_tick
        if this_tick.task_rng is None:
            this_tick.task_rng = self.streams.task_spawn(t)
        blocked = {self.grid.cell(px, py) for a, (px, py, _) in state.poses.items() if a in state.live}
        blocked.update(state.ghost_cells)
        for task in state.tasks:
            blocked.add(task.pickup)
            blocked.add(task.delivery)
        cells = spawn_task(self.grid, blocked, this_tick.task_rng)
        if cells is None:
            return False
        self._add_task(cells[0], cells[1], t)
        return True

    def _add_task(self, pickup: int, delivery: int, t: int) -> None:
        # Unique for the whole run (the reference reuses ids after delivery; nothing reads them,
        # so unique ids change no result and keep messages unambiguous).
        self.state.last_task_id += 1
        rec = TaskRecord(self.state.last_task_id, pickup, delivery, t)
        self.state.tasks.append(rec)
        self.books.by_id[rec.id] = rec
        self.this_tick.events.append(TaskEvent("spawned", rec.id, None, pickup, delivery))

    # ------------------------------------------------------------------ what the robots report
    def book_states(self, now: dict[int, tuple[int, int, int]]) -> None:
        """Take this tick's States (``now``: their poses): poses, statuses, A* calls, pickups, progress."""
        state, t = self.state, self.state.tick
        state.poses.update(now)
        state.pose_tick = t
        holders = {task.agent for task in state.tasks}
        for a in sorted(state.live & state.states.keys()):
            st = state.states[a]
            # a task taken from the robot this tick (a robot that stopped blocks its cells) leaves it
            # idle, whatever its State, sent before the Release reached it, says
            state.status[a] = st.status if a in holders else Status.IDLE
            state.last_calls[a] = st.astar_calls
            if st.picked is not None:
                rec = self.books.by_id.get(st.picked)
                # a pickup counts only of the robot's own task, on its pickup cell (audited: where the
                # verified route has it)
                if rec is not None and rec.picked is None and rec.agent == a and a in holders and \
                        self.grid.cell(st.x, st.y) == rec.pickup:
                    rec.picked, rec.min_task = t, st.min_task
                    self.this_tick.events.append(TaskEvent("picked", rec.id, a, st.min_task))
        self._watch_progress()

    def _watch_progress(self) -> None:
        """Robots that have come no closer to their goal for ``stuck_after`` ticks (and when they
        got going again): a pickup or delivery drive that stalls is what starvation looks like."""
        state, t, grid, k = self.state, self.state.tick, self.grid, self.config.stuck_after
        goals = {task.agent: task for task in state.tasks if task.agent is not None and task.agent in state.live}
        open_ = {e[0]: e for e in state.stuck if e[2] < 0}
        for a in list(state.progress):
            if a not in goals:
                del state.progress[a]
                if a in open_:
                    open_.pop(a)[2] = t
        for a, task in goals.items():
            x, y, h = state.poses[a]
            picked = 0 if task.picked is None else 1
            d = min_time(grid, grid.cell(x, y), h, task.delivery if picked else task.pickup)
            p = state.progress.get(a)
            if p is None or p[0] != task.id or p[1] != picked or d < p[2]:
                state.progress[a] = [task.id, picked, d, t]
                if a in open_:
                    open_.pop(a)[2] = t
            elif t - p[3] >= k and a not in open_:
                state.stuck.append([a, p[3], -1])
                log.info("agent %d has come no closer to its goal since tick %d", a, p[3])

    def claims(self, t: int) -> list[m.Claim]:
        """The right of way of tick ``t`` (:mod:`engine.traffic.right_of_way`) from the last tick's books."""
        state, grid = self.state, self.grid
        if self.traffic.right_of_way <= 0 or t < 2:
            return []
        poses = {a: (grid.cell(x, y), h) for a, (x, y, h) in state.poses.items()}  # the stopped block too
        goals = {task.agent: task.delivery if task.picked is not None else task.pickup
                 for task in state.tasks if task.agent is not None and task.agent in state.live}
        since = {a: p[3] for a, p in state.progress.items()}
        moving = set()
        for a in state.live:
            tr = state.trajectories.get(a)
            if tr is not None and any(tr.actions[max(0, t - 1 - tr.t0):]):
                moving.add(a)
        return [m.Claim(a, [grid.xy(c) for c in cells])
                for a, cells in self.traffic.claims(grid, poses, goals, since, moving, t - 1).items()]

    # ------------------------------------------------------------------ the stages
    def close(self) -> list[Envelope]:
        """Book the deliveries, in task-list order, and release their agents."""
        state, out = self.state, []
        finished = [task for task in state.tasks if task.agent is not None and self._delivers(task)]
        for task in finished:
            task.completed = state.tick
            state.tasks.remove(task)
            self.books.completed.setdefault(task.agent, []).append(task)
            self.this_tick.delivered.append(task)
            state.status[task.agent] = Status.IDLE
            self.this_tick.events.append(TaskEvent("delivered", task.id, task.agent))
            delay = max(0, task.delay())
            if self.auditor is not None:
                self.auditor.credit(task.agent, delay)
            out.append(self.outbox.send(task.agent, m.Release, agent=task.agent, task=task.id, delay=delay))
        return out

    def _delivers(self, task: TaskRecord) -> bool:
        """Whether the State of the task's robot delivers it: the task picked up, the robot on its
        delivery cell (audited: where the verified route has it), not just saying so."""
        st = self.state.states.get(task.agent)
        return st is not None and st.at_delivery and st.task == task.id and task.picked is not None \
            and self.grid.cell(st.x, st.y) == task.delivery

    def top_up(self) -> None:
        """Spawn tasks until the pool is full, or until no task fits."""
        # lifelong goals are drawn when they are handed out, not kept in a pool
        if (self.layout is not None and not self.layout.spawn_tasks) or self.config.tasks == "lifelong":
            return
        while self.order.pool_short(sum(1 for task in self.state.tasks if task.agent is None),
                                    len(self.state.tasks), len(self.ids)):
            if not self._spawn_task(self.state.tick):
                break

    def assign(self) -> list[Envelope]:
        """Hand out tasks (the ones handed out are this tick's ``assigned``, awaiting their acks)."""
        state, t = self.state, self.state.tick
        if self.config.tasks == "lifelong":
            return self._hand_out(self._goals())
        cands = []
        idle = [a for a in sorted(state.live) if state.status[a] == Status.IDLE]
        allowed = self._may_work(idle) if self.traffic.shelf_cap else set(idle)
        for a in sorted(state.live):
            st = state.status[a]
            if (st == Status.IDLE and a in allowed) or st == Status.CARRY:
                report = state.states[a]
                delivery = self.books.by_id[report.task].delivery if st == Status.CARRY else None
                cands.append(Candidate(a, st, self.grid.cell(report.x, report.y), report.heading, report.remaining,
                                       delivery))
        open_tasks = [OpenTask(task.id, task.pickup, task.spawned) for task in state.tasks if task.agent is None]
        if not cands or not open_tasks:
            return []
        # a shuffle of one candidate draws nothing: no generator is needed for it
        shuffle = self.streams.assignment(t) if len(cands) > 1 else None
        return self._hand_out(assign(self.grid, cands, open_tasks, t, self.config.alpha, shuffle))

    def _goals(self) -> list[tuple[int, int]]:
        """Lifelong MAPF: a new goal for every idle robot, in id order, a station drawn uniformly
        from those no robot stands on, no stopped robot blocks and no other goal holds (under a
        shelf cap, for the idle robots that may work)."""
        state, grid = self.state, self.grid
        idle = [a for a in sorted(state.live) if state.status[a] == Status.IDLE]
        if not idle:
            return []
        if self.goal_source is not None:  # goals from outside (sim/fleet.py)
            pairs = []
            for a in idle:
                goal = self.goal_source(a)
                if goal is not None:
                    self._add_task(goal, goal, state.tick)
                    pairs.append((a, state.last_task_id))
            return pairs
        if self.traffic.shelf_cap:
            idle = sorted(self._may_work(idle))
        rng = self.streams.task_spawn(state.tick)
        taken = {grid.cell(px, py) for a, (px, py, _) in state.poses.items() if a in state.live}
        taken.update(state.ghost_cells)
        taken.update(task.pickup for task in state.tasks)
        pairs = []
        for a in idle:
            cands = [c for c in grid.task_cells if c not in taken]
            if not cands:
                break
            goal = cands[int(rng.choice(len(cands)))]
            taken.add(goal)
            self._add_task(goal, goal, state.tick)
            pairs.append((a, state.last_task_id))
        return pairs

    def _may_work(self, idle: list[int]) -> set[int]:
        """The idle robots that may get work under the shelf cap (:mod:`engine.traffic.shelf_cap`)."""
        state, grid = self.state, self.grid
        where = {a: grid.cell(*state.poses[a][:2]) for a in state.live}
        busy = [(a, where[a]) for a in sorted(state.live) if state.status[a] != Status.IDLE]
        return self.traffic.may_work(grid.map, [(a, where[a]) for a in idle], busy)

    def _hand_out(self, pairs: list[tuple[int, int]]) -> list[Envelope]:
        """Send each (agent, task) its Assign."""
        state, t = self.state, self.state.tick
        out = []
        for a, tid in pairs:
            task = self.books.by_id[tid]
            task.agent, task.assigned = a, t
            state.status[a] = Status.PICKUP
            px, py = self.grid.xy(task.pickup)
            dx, dy = self.grid.xy(task.delivery)
            out.append(self.outbox.send(a, m.Assign, agent=a, task=tid, pickup_x=px, pickup_y=py,
                                        delivery_x=dx, delivery_y=dy))
        self.this_tick.assigned = [tid for _, tid in pairs]
        return out

    def refuse_ack(self, msg: m.AssignAck) -> str | None:
        """Why an AssignAck cannot be taken (stale, not of a task handed out now, a repeat), or None."""
        if msg.tick != self.state.tick:
            return f"an acknowledgement of tick {msg.tick} in tick {self.state.tick}"
        task = self.books.by_id.get(msg.task)
        if task is None or task.agent != msg.sender or msg.task not in self.this_tick.assigned:
            return f"task {msg.task} was not handed to agent {msg.sender} in this tick"
        if msg.task in self.this_tick.acks:
            return f"task {msg.task} is acknowledged already"
        return None

    def audit_ack(self, msg: m.AssignAck) -> tuple[str, str] | None:
        """What the audit finds wrong in an AssignAck taken (None: nothing, or no audit)."""
        if self.auditor is None:
            return None
        wrong = self.auditor.check_ack(msg, self.state.states[msg.sender], self.books.by_id[msg.task])
        if wrong is None and msg.picked:
            self.auditor.picked_up(msg.sender)
        return wrong

    def book_acks(self) -> None:
        """Book the tick's AssignAcks, all in, in assignment order (whatever order they arrived in)."""
        this_tick = self.this_tick
        for tid in this_tick.assigned:
            ack = this_tick.acks[tid]
            task = self.books.by_id[tid]
            task.min_pickup = ack.min_pickup
            self.state.status[ack.sender] = ack.status
            this_tick.events.append(TaskEvent("assigned", tid, ack.sender, ack.min_pickup))
            if ack.picked and task.picked is None:
                task.picked, task.min_task = self.state.tick, ack.min_task
                this_tick.events.append(TaskEvent("picked", tid, ack.sender, ack.min_task))
