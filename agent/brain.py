"""The agent brain: messages in, messages out, no sockets (DESIGN.md layer 3).

It alone owns its pose, route, task and Karma balance, and it dispatches every message: what
comes too early waits (:mod:`agent.waiting`), what the coordinator asks twice is answered as
before (:mod:`agent.requests`). The rest is in parts it holds, each with one job: the planner's side
(:mod:`agent.planner_side`) drives the agent's turn, the engine's Algorithm 1, over messages; the
partner's side (:mod:`agent.partner_side`) answers other planners' Offers and settles their
Decisions; :mod:`agent.others` keeps the routes of the other robots. None of them writes the
agent's own state: the planner's side asks the brain to, the partner's side says what to change.
So the same brain runs over an in-memory bus or over Zenoh.
"""

from __future__ import annotations

from collections import Counter

import msgspec

from karma_dmapf.agent.others import Others
from karma_dmapf.agent.partner_side import PartnerSide
from karma_dmapf.agent.planner_side import PlannerSide
from karma_dmapf.agent.requests import Requests
from karma_dmapf.agent.waiting import WaitingRoom
from karma_dmapf.engine import karma
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.reservations import Trajectory as Traj
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.engine.search import min_time
from karma_dmapf.engine.steps import STEP_ORDERS
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.engine.turn import Rules
from karma_dmapf.engine.types import Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import Refusals
from karma_dmapf.protocol.messages import ALL, COORDINATOR, COUNTED, Envelope


class AgentBrain:
    """A robot's decisions and its own state."""

    def __init__(self, agent_id: int, config: SimConfig, view: TrajectoryView | None = None,
                 run: str = "", streams=None) -> None:
        self.id = agent_id
        self.config = config
        self.run = run
        self.grid = grid_for(config)
        self.view = view if view is not None else TrajectoryView(self.grid, config.depth)
        # In reference mode the simulator hands every brain the one shared generator.
        self.streams = streams if streams is not None else make_streams(config.streams, config.seed)
        self.planner = Planner(self.grid, config.planning_horizon, config.max_iterations,
                               exact=config.exact_planner, traffic=Traffic.of(config))
        self.rules = Rules.of(config)
        self.order = STEP_ORDERS[config.step_order]
        self.status = Status.IDLE
        self.task: int | None = None
        self.pickup = -1
        self.delivery = -1
        self.balance = float(config.initial_karma)
        self.version = 0
        self.tick = 0
        self.seq = 0
        self.finished = False  # the coordinator has the result: the agent may leave
        self.wire_stats: dict[str, int] = {}  # transport counters for the final Report (runtime)
        self.requests = Requests()
        if config.tasks == "lifelong":  # a goal is any free cell (a host may give any)
            self._stations = (frozenset(self.grid.spawn_cells),) * 2
        else:
            self._stations = frozenset(self.grid.pickup_cells), frozenset(self.grid.delivery_cells)
        #: messages this brain turned away because they contradict what it knows
        self.refusals = Refusals(f"agent {agent_id}")
        self.others = Others(agent_id, config.agents, self.grid, self.view, self.refusals)
        self.waiting = WaitingRoom(agent_id, self.others)
        self.planner_side = PlannerSide(agent_id, self, self.view, self.planner, self.rules, self.streams,
                                        self.requests, config.agents)
        self.partner_side = PartnerSide(agent_id, self.view, self.planner, self.rules, self.streams,
                                        self.refusals, self.message)

    # ------------------------------------------------------------------ helpers
    def message(self, cls, **kw) -> m.Message:
        """A message of this agent, numbered in its sequence."""
        self.seq += 1
        return cls(run=self.run, tick=self.tick, sender=self.id, seq=self.seq, **kw)

    @property
    def target(self) -> int | None:
        """The cell the agent is driving to, if it has a task."""
        if self.status == Status.PICKUP:
            return self.pickup
        if self.status == Status.CARRY:
            return self.delivery
        return None

    def planning_goal(self) -> int | None:
        """What this agent plans to now: its target, or a waypoint on the way to a target
        beyond the planning horizon (:meth:`engine.planning.Planner.aim`)."""
        return self.planner.aim(*self.view.pose(self.id), self.target)

    def cell(self) -> int:
        """Current cell."""
        return self.view.cell(self.id)

    def heading(self) -> int:
        """Current heading."""
        return self.view.heading(self.id)

    def commit(self, actions, version: int | None = None) -> Envelope:
        """Adopt a route from the current pose and publish it."""
        self.version = self.version + 1 if version is None else version
        traj = Traj.build(self.grid, self.id, self.version, self.tick, *self.view.pose(self.id),
                          tuple(actions))
        self.view.update(traj)
        return ALL, self._traj_msg(traj)

    def _traj_msg(self, traj: Traj, sequenced: bool = True) -> m.Trajectory:
        x, y = self.grid.xy(traj.cell)
        fields = dict(agent=traj.agent, version=traj.version, t0=traj.t0, x=x, y=y, heading=traj.heading,
                      actions=list(traj.actions))
        if sequenced:
            return self.message(m.Trajectory, **fields)
        return m.Trajectory(run=self.run, tick=self.tick, sender=self.id, seq=0, **fields)

    def settle(self, balance: float) -> None:
        """Take the balance a negotiation of this agent's own turn left it with."""
        self.balance = balance

    def _apply_transfers(self, transfers) -> None:
        """Move the Karma of a negotiation this agent was the partner of, or of a levy it heard."""
        self.balance = karma.apply(self.id, self.balance, transfers, self.rules.limits, self.rules.n_agents)

    def _pick_up(self) -> int:
        """Switch to carrying at the pickup cell; returns the unobstructed delivery time."""
        self.status = Status.CARRY
        if self.rules.policy.resets_on_pickup:
            self.balance = float(self.config.initial_karma)
        return min_time(self.grid, *self.view.pose(self.id), self.delivery)

    # ------------------------------------------------------------------ dispatch
    def handle(self, msg: m.Message) -> list[Envelope]:
        """React to one message; returns the messages to send."""
        kind = type(msg)
        if kind is m.Trajectory:
            self.others.take(msg)
            return self._resume_waiting() if self.waiting.held else []
        handler = self._HANDLERS.get(kind)
        if handler is None:
            return []
        if not self.tick - 1 <= msg.tick <= self.tick + 1 and kind is not m.Start:
            return self._refuse(msg, "tick", f"tick {msg.tick} while this agent is at tick {self.tick}")
        key = self.requests.key(msg)
        if key is not None:
            answers = self.requests.answers(msg.tick, key)
            if answers is not None:
                return self._replay(answers)
        vet = _VET.get(kind)
        if vet is not None:
            wrong = vet(self, msg)
            if wrong is not None:
                return self._refuse(msg, *wrong)
        if key is not None:
            self.requests.taken(msg.tick, key)
        if kind in COUNTED and msg.sender != self.id:
            self.waiting.count(msg)
        if not self.waiting.ready(msg):
            self.waiting.hold(msg)
            return []
        out = handler(self, msg)
        if self.waiting.held and kind in COUNTED:
            out.extend(self._resume_waiting())
        return out

    def _refuse(self, msg: m.Message, reason: str, detail: str = "") -> list[Envelope]:
        self.refusals.refuse(type(msg).__name__, msg.sender, reason, detail)
        return []

    def _replay(self, answers: list[Envelope]) -> list[Envelope]:
        """The answers given to a request seen before, numbered anew (the receiver may have seen
        the old numbers); nothing while the first one is still being worked on."""
        out = []
        for dest, msg in answers:
            self.seq += 1
            out.append((dest, msgspec.structs.replace(msg, seq=self.seq)))
        return out

    def missing(self, versions: list[int]) -> list[int]:
        """Agents whose trajectory this agent holds in an older version than the fleet vector
        ``versions`` says."""
        return self.others.missing(versions)

    def wanted(self) -> list[int]:
        """Agents whose newer trajectory a waiting Turn or Offer needs (for the runtime to fetch)."""
        return self.waiting.wanted()

    def _resume_waiting(self) -> list[Envelope]:
        out: list[Envelope] = []
        while (msg := self.waiting.next_ready()) is not None:
            out.extend(self._HANDLERS[type(msg)](self, msg))
        return out

    def latest_trajectory(self) -> m.Trajectory | None:
        """This agent's current trajectory as a message (what its queryable serves). It carries
        no sequence number: it may be asked for from another thread, at any time."""
        traj = self.view.trajectories.get(self.id)
        return None if traj is None else self._traj_msg(traj, sequenced=False)

    # ------------------------------------------------------------------ the coordinator's orders
    def _on_start(self, msg: m.Start) -> list[Envelope]:
        self.others.placed(msg.poses)
        for p in msg.poses:
            if p.agent == self.id:
                self.tick = msg.tick
                self.version = 1
                traj = Traj.build(self.grid, self.id, 1, msg.tick, self.grid.cell(p.x, p.y), p.heading, ())
                self.view.update(traj)
                return self.requests.answered(msg.tick, ("start",), [(ALL, self._traj_msg(traj))])
        return []

    def _on_tick(self, msg: m.Tick) -> list[Envelope]:
        t = msg.tick
        self.tick = t
        self.view.set_tick(t)
        self.others.take_claims(msg)
        self.requests.forget_before(t - 1)
        self.partner_side.tidy(t - 1)
        tr = self.view.trajectories[self.id]
        k = tr.offset(t)
        cell, heading, remaining = tr.cells[k], tr.heads[k], tr.n - k
        picked, min_task = None, 0
        if self.status == Status.PICKUP and cell == self.pickup and (remaining == 0 or self.order.pickup_in_passing):
            picked, min_task = self.task, self._pick_up()
        at_delivery = self.status == Status.CARRY and cell == self.delivery
        x, y = self.grid.xy(cell)
        return self.requests.answered(t, ("tick",), [(COORDINATOR, self.message(
            m.State, x=x, y=y, heading=heading, status=int(self.status), task=self.task,
            remaining=remaining, balance=self.balance, version=self.version,
            at_delivery=at_delivery, picked=picked, min_task=min_task,
            astar_calls=self.planner.calls))])

    def _on_release(self, msg: m.Release) -> list[Envelope]:
        # judged here, not on arrival: one that waited for its Gone is judged once the Gone is in
        wrong = _vet_release(self, msg)
        if wrong is not None:
            return self._refuse(msg, *wrong)
        self.status, self.task, self.pickup, self.delivery = Status.IDLE, None, -1, -1
        self.balance = self.rules.credited(self.balance, msg.delay)
        return []

    def _on_assign(self, msg: m.Assign) -> list[Envelope]:
        self.task = msg.task
        self.pickup = self.grid.cell(msg.pickup_x, msg.pickup_y)
        self.delivery = self.grid.cell(msg.delivery_x, msg.delivery_y)
        if self.cell() == self.pickup and self.order.pickup_on_assign:
            min_task = self._pick_up()
            ack = self.message(m.AssignAck, task=msg.task, status=int(self.status), min_pickup=0,
                               picked=True, min_task=min_task)
        else:
            self.status = Status.PICKUP
            ack = self.message(m.AssignAck, task=msg.task, status=int(self.status),
                               min_pickup=min_time(self.grid, *self.view.pose(self.id), self.pickup),
                               picked=False, min_task=0)
        return self.requests.answered(msg.tick, ("assign", msg.task), [(COORDINATOR, ack)])

    def _on_end(self, msg: m.End) -> list[Envelope]:
        self.tick = msg.tick
        return self.requests.answered(msg.tick, ("end",), [(COORDINATOR, self.message(
            m.Report, astar_calls=self.planner.calls, balance=self.balance, wire=dict(self.wire_stats)))])

    def _on_finished(self, msg: m.Finished) -> list[Envelope]:
        self.finished = True
        return []

    def _on_gone(self, msg: m.Gone) -> list[Envelope]:
        self.others.stopped(msg)
        out = []
        asking = self.planner_side.asking
        if asking is not None and asking[0] == msg.agent:
            out.extend(self.bid_timed_out())
        if self.waiting.held:
            out.extend(self._resume_waiting())
        return out

    def _on_freeze(self, msg: m.Freeze) -> list[Envelope]:
        if self.view.remaining(self.id):
            return [self.commit(())]
        return []

    # ------------------------------------------------------------------ the other side
    def _on_offer(self, msg: m.Offer) -> list[Envelope]:
        """j's side: Δ_j and an alternative avoiding the planner's path."""
        if not self.partner_side.admits(msg, busy=self.planner_side.active):
            return []
        return [self.partner_side.bid(msg, self.planning_goal(), self.status == Status.IDLE, self.balance)]

    def _on_decision(self, msg: m.Decision) -> list[Envelope]:
        """Settle the negotiation as the planner did; adopt the alternative if this agent gave way."""
        settled = self.partner_side.decision(msg)
        if settled is None:
            return []
        self._apply_transfers(settled.transfers)
        return [] if settled.route is None else [self.commit(settled.route, version=settled.version)]

    def _on_restore(self, msg: m.Restore) -> list[Envelope]:
        given_up = self.partner_side.restore(msg)
        return [] if given_up is None else [self.commit(given_up, version=msg.version)]

    def _on_levy(self, msg: m.Levy) -> list[Envelope]:
        transfers = self.partner_side.levy(msg)
        if transfers:
            self._apply_transfers(transfers)
        return []

    # ------------------------------------------------------------------ the planner's side
    def _on_turn(self, msg: m.Turn) -> list[Envelope]:
        self.tick = msg.tick
        return self.planner_side.start(msg, self.planning_goal(), self.balance)

    def _on_bid(self, msg: m.Bid) -> list[Envelope]:
        return self.planner_side.on_bid(msg)

    def bid_timed_out(self) -> list[Envelope]:
        """The agent asked did not answer in time: it is a fixed obstacle for this decision."""
        return self.planner_side.timed_out()

    @property
    def asking(self) -> tuple[int, int] | None:
        """(agent, round) of the Offer whose Bid this agent is waiting for, if any."""
        return self.planner_side.asking

    @property
    def cases(self) -> Counter[str]:
        """Negotiations of this agent's turns, per case."""
        return self.planner_side.cases

    _HANDLERS: dict = {
        m.Start: _on_start,
        m.Tick: _on_tick,
        m.Release: _on_release,
        m.Assign: _on_assign,
        m.End: _on_end,
        m.Offer: _on_offer,
        m.Decision: _on_decision,
        m.Restore: _on_restore,
        m.Levy: _on_levy,
        m.Turn: _on_turn,
        m.Bid: _on_bid,
        m.Gone: _on_gone,
        m.Freeze: _on_freeze,
        m.Finished: _on_finished,
    }


# ---------------------------------------------------------------------- what the brain's state rules out
def _vet_start(brain: AgentBrain, msg: m.Start) -> tuple[str, str] | None:
    return ("repeat", "a second Start of the run") if brain.version else None


def _vet_assign(brain: AgentBrain, msg: m.Assign) -> tuple[str, str] | None:
    if msg.agent != brain.id:
        return "address", f"an assignment for agent {msg.agent}"
    if brain.status != Status.IDLE:
        return "busy", f"task {msg.task} while it drives task {brain.task}"
    pickup, delivery = brain.grid.cell(msg.pickup_x, msg.pickup_y), brain.grid.cell(msg.delivery_x, msg.delivery_y)
    pickups, deliveries = brain._stations
    same = pickup == delivery and brain.config.tasks == "delivery"  # a lifelong goal is both
    if same or pickup not in pickups or delivery not in deliveries:
        return "cells", f"task cells {(msg.pickup_x, msg.pickup_y)}, {(msg.delivery_x, msg.delivery_y)}"
    return None


def _vet_release(brain: AgentBrain, msg: m.Release) -> tuple[str, str] | None:
    if msg.agent != brain.id or msg.task != brain.task:
        return "task", f"a release of task {msg.task}, which this agent does not hold"
    delivered = brain.status == Status.CARRY and brain.cell() == brain.delivery
    blocked = {c for cells in brain.view.ghosts.values() for c in cells}
    if not delivered and brain.pickup not in blocked and brain.delivery not in blocked:
        return "release", f"task {msg.task} is neither delivered nor blocked by a stopped robot"
    return None


def _vet_turn(brain: AgentBrain, msg: m.Turn) -> tuple[str, str] | None:
    if msg.agent != brain.id:
        return "address", f"the turn of agent {msg.agent}"
    if brain.planner_side.active:
        return "turn", "a turn while another one is under way"
    return None


_VET = {m.Start: _vet_start, m.Assign: _vet_assign, m.Turn: _vet_turn}
