"""The agent brain: messages in, messages out, no sockets (DESIGN.md layer 3).

It alone owns its pose, route, task and Karma balance. Its planning turn is a generator that
yields the messages it sends; a message that needs an answer (an Offer) suspends the turn
until the Bid arrives, so the same brain runs over an in-memory bus or over Zenoh.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Generator

import msgspec

from engine.astar import min_time
from engine.config import SimConfig
from engine.grid import grid_of
from engine.negotiation import (
    RULES,
    Limits,
    Sides,
    case_key,
    peer_payment,
    society_credit,
    society_debit,
    society_share,
)
from engine.planning import Planner
from engine.reservations import Trajectory as Traj
from engine.reservations import TrajectoryView
from engine.streams import make_streams, toss
from engine.types import INF, Status
from protocol import messages as m

log = logging.getLogger(__name__)

ALL = -1  # destination: every agent (and the coordinator)
# Messages of a tick that change an agent's state, counted for Tick.expect, Turn.expect and
# Offer.expect (a Levy is a broadcast; an agent does not count its own).
_COUNTED = (m.Release, m.Assign, m.Turn, m.Decision, m.Restore, m.Levy)
_ASK, _SEND = 0, 1

Envelope = tuple[int, m.Message]


def _wire(delta: int) -> int | None:
    return None if delta == INF else delta


def _unwire(delta: int | None) -> int:
    return INF if delta is None else delta


class AgentBrain:
    """A robot's decisions and its own state."""

    def __init__(self, agent_id: int, config: SimConfig, view: TrajectoryView | None = None,
                 run: str = "", streams=None) -> None:
        self.id = agent_id
        self.config = config
        self.run = run
        self.grid = grid_of(config.size)
        self.view = view if view is not None else TrajectoryView(self.grid, config.depth)
        # In reference mode the simulator hands every brain the one shared generator.
        self.streams = streams if streams is not None else make_streams(config.streams, config.seed)
        self.planner = Planner(self.grid, config.planning_horizon, config.max_iterations,
                               exact=config.exact_planner)
        self.limits = Limits(config.min_balance, config.max_balance)
        self._v1 = config.step_order == "v1"
        self.n_agents = config.agents
        self.status = Status.IDLE
        self.task: int | None = None
        self.pickup = -1
        self.delivery = -1
        self.balance = float(config.initial_karma)
        self.version = 0
        self.tick = 0
        self.seq = 0
        self.cases: Counter[str] = Counter()
        self._turn: Generator | None = None
        self._bids: dict[tuple[int, int, int], list[int]] = {}  # (tick, planner, round) -> alt
        # A Turn or an Offer that needs trajectories this agent has not seen yet waits here
        # until they arrive (over a network nothing orders messages of different senders).
        self._waiting: list[m.Message] = []
        self._got: Counter[int] = Counter()  # per tick: orders and outcomes received
        self._asking: tuple[int, int] | None = None  # (agent, round) whose Bid the turn awaits
        self.finished = False  # the coordinator has the result: the agent may leave
        self.wire_stats: dict[str, int] = {}  # transport counters for the final Report (runtime)
        # Requests of the coordinator seen so far, and the answers given to them: a restarted
        # coordinator runs the interrupted tick again, and a request seen before is answered
        # as it was then (never executed twice, never counted twice for ``expect``).
        self._requests: dict[int, dict[tuple, list[Envelope]]] = {}  # tick -> key -> answers
        self._turn_key: tuple | None = None
        self._partners_owed: dict[int, int] = {}  # this tick's counts of the others, from the Turn

    # ------------------------------------------------------------------ helpers
    def _msg(self, cls, **kw) -> m.Message:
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

    def cell(self) -> int:
        """Current cell."""
        return self.view.cell(self.id)

    def heading(self) -> int:
        """Current heading."""
        return self.view.heading(self.id)

    def _commit(self, actions, version: int | None = None) -> Envelope:
        """Adopt a route from the current pose and publish it."""
        self.version = self.version + 1 if version is None else version
        traj = Traj.build(self.grid, self.id, self.version, self.tick, self.cell(), self.heading(),
                          tuple(actions))
        self.view.update(traj)
        return ALL, self._traj_msg(traj)

    def _traj_msg(self, traj: Traj, sequenced: bool = True) -> m.Trajectory:
        x, y = self.grid.xy(traj.cell)
        fields = dict(agent=traj.agent, version=traj.version, t0=traj.t0, x=x, y=y, heading=traj.heading,
                      actions=list(traj.actions))
        if sequenced:
            return self._msg(m.Trajectory, **fields)
        return m.Trajectory(run=self.run, tick=self.tick, sender=self.id, seq=0, **fields)

    def _versions(self) -> list[tuple[int, int]]:
        return [(a, self.view.trajectories[a].version) for a in self.view.ids]

    def _pick_up(self) -> int:
        """Switch to carrying at the pickup cell; returns the unobstructed delivery time."""
        self.status = Status.CARRY
        if self.config.karma_reset:
            self.balance = float(self.config.initial_karma)
        return min_time(self.grid, self.cell(), self.heading(), self.delivery)

    # ------------------------------------------------------------------ dispatch
    def handle(self, msg: m.Message) -> list[Envelope]:
        """React to one message; returns the messages to send."""
        kind = type(msg)
        if kind is m.Trajectory:
            self._on_trajectory(msg)
            return self._resume_waiting() if self._waiting else []
        handler = self._HANDLERS.get(kind)
        if handler is None:
            return []
        key = _request_key(msg)
        if key is not None:
            seen = self._requests.setdefault(msg.tick, {})
            if key in seen:
                return self._replay(seen[key])
            seen[key] = []
        if kind in _COUNTED and msg.sender != self.id:
            self._got[msg.tick] += 1
        if not self._ready(msg):
            self._waiting.append(msg)
            return []
        out = handler(self, msg)
        if self._waiting and kind in _COUNTED:
            out.extend(self._resume_waiting())
        return out

    def _replay(self, answers: list[Envelope]) -> list[Envelope]:
        """The answers given to a request seen before, numbered anew (the receiver may have seen
        the old numbers); nothing while the first one is still being worked on."""
        out = []
        for dest, msg in answers:
            self.seq += 1
            out.append((dest, msgspec.structs.replace(msg, seq=self.seq)))
        return out

    def _answered(self, tick: int, key: tuple, out: list[Envelope]) -> list[Envelope]:
        self._requests.setdefault(tick, {})[key] = list(out)
        return out

    def _ready(self, msg: m.Message) -> bool:
        kind = type(msg)
        if kind is m.Turn:
            return not self.missing(msg.versions) and self._got[msg.tick] >= self._owed(msg)
        if kind is m.Offer:
            return not self.missing(msg.versions) and self._got[msg.tick] >= msg.expect
        if kind is m.Tick:
            return self._got[msg.tick - 1] >= self._owed(msg)
        if kind is m.End:
            return self._got[msg.tick] >= self._owed(msg)
        return True

    def _owed(self, msg: m.Tick | m.End | m.Turn) -> int:
        for a, n in msg.expect:
            if a == self.id:
                return n
        return 0

    def missing(self, versions) -> list[int]:
        """Agents whose trajectory this agent holds in an older version than ``versions``."""
        trajs, ghosts = self.view.trajectories, self.view.ghosts
        return [a for a, v in versions
                if a != self.id and a not in ghosts and (a not in trajs or trajs[a].version < v)]

    def wanted(self) -> list[int]:
        """Agents whose newer trajectory a waiting Turn or Offer needs (for the runtime to fetch)."""
        out: set[int] = set()
        for msg in self._waiting:
            if type(msg) is m.Turn or type(msg) is m.Offer:
                out.update(self.missing(msg.versions))
        return sorted(out)

    def _resume_waiting(self) -> list[Envelope]:
        out: list[Envelope] = []
        progress = True
        while progress and self._waiting:
            progress = False
            for msg in list(self._waiting):
                if self._ready(msg):
                    self._waiting.remove(msg)
                    out.extend(self._HANDLERS[type(msg)](self, msg))
                    progress = True
                    break  # handling one may make or break the readiness of others
        return out

    def latest_trajectory(self) -> m.Trajectory | None:
        """This agent's current trajectory as a message (what its queryable serves). It carries
        no sequence number: it may be asked for from another thread, at any time."""
        traj = self.view.trajectories.get(self.id)
        return None if traj is None else self._traj_msg(traj, sequenced=False)

    def _on_start(self, msg: m.Start) -> list[Envelope]:
        for p in msg.poses:
            if p.agent == self.id:
                self.tick = msg.tick
                self.version = 1
                traj = Traj.build(self.grid, self.id, 1, msg.tick, self.grid.cell(p.x, p.y), p.heading, ())
                self.view.update(traj)
                return self._answered(msg.tick, ("start",), [(ALL, self._traj_msg(traj))])
        return []

    def _on_trajectory(self, msg: m.Trajectory) -> None:
        if msg.agent == self.id or msg.agent in self.view.ghosts:
            return
        known = self.view.trajectories.get(msg.agent)
        if known is not None and known.version >= msg.version:
            return
        self.view.update(Traj.build(self.grid, msg.agent, msg.version, msg.t0,
                                    self.grid.cell(msg.x, msg.y), msg.heading, msg.actions))

    def _on_tick(self, msg: m.Tick) -> list[Envelope]:
        t = msg.tick
        self.tick = t
        view = self.view
        view.set_tick(t)
        if len(self._requests) > 2:
            for old in [k for k in self._requests if k < t - 1]:
                del self._requests[old]  # a resumed run goes back one tick at most
        tr = view.trajectories[self.id]
        k = tr.offset(t)
        cell, heading, remaining = tr.cells[k], tr.heads[k], tr.n - k
        picked, min_task = None, 0
        # v2 also counts passing over the pickup mid-route; v1 only a route that ended there
        if self.status == Status.PICKUP and cell == self.pickup and (remaining == 0 or not self._v1):
            picked, min_task = self.task, self._pick_up()
        at_delivery = self.status == Status.CARRY and cell == self.delivery
        x, y = self.grid.xy(cell)
        return self._answered(t, ("tick",), [(m.COORDINATOR, self._msg(
            m.State, x=x, y=y, heading=heading, status=int(self.status), task=self.task,
            remaining=remaining, balance=self.balance, version=self.version,
            at_delivery=at_delivery, picked=picked, min_task=min_task,
            astar_calls=self.planner.calls))])

    def _on_release(self, msg: m.Release) -> list[Envelope]:
        if msg.task == self.task:
            self.status, self.task, self.pickup, self.delivery = Status.IDLE, None, -1, -1
        return []

    def _on_assign(self, msg: m.Assign) -> list[Envelope]:
        self.task = msg.task
        self.pickup = self.grid.cell(msg.pickup_x, msg.pickup_y)
        self.delivery = self.grid.cell(msg.delivery_x, msg.delivery_y)
        if self.cell() == self.pickup and not self._v1:  # v1 picks up at its next step
            min_task = self._pick_up()
            ack = self._msg(m.AssignAck, task=msg.task, status=int(self.status), min_pickup=0,
                            picked=True, min_task=min_task)
        else:
            self.status = Status.PICKUP
            ack = self._msg(m.AssignAck, task=msg.task, status=int(self.status),
                            min_pickup=min_time(self.grid, self.cell(), self.heading(), self.pickup),
                            picked=False, min_task=0)
        return self._answered(msg.tick, ("assign", msg.task), [(m.COORDINATOR, ack)])

    def _on_end(self, msg: m.End) -> list[Envelope]:
        self.tick = msg.tick
        return self._answered(msg.tick, ("end",), [(m.COORDINATOR, self._msg(
            m.Report, astar_calls=self.planner.calls, balance=self.balance, wire=dict(self.wire_stats)))])

    def _on_finished(self, msg: m.Finished) -> list[Envelope]:
        self.finished = True
        return []

    # ------------------------------------------------------------------ the other side
    def _on_offer(self, msg: m.Offer) -> list[Envelope]:
        """j's side: cost to change, avoiding the planner's path (the planner left out, fix #1)."""
        i = msg.sender
        cells = Traj.build(self.grid, i, 0, self.tick, self.view.cell(i), self.view.heading(i),
                           msg.actions).cells
        delta, alt = self.planner.cost_to_change(
            self.view, self.id, self.target, cells, without=(i,), fix_unplanned=True,
            idle_infeasible=False)
        self._bids[(msg.tick, i, msg.round)] = alt
        return [(i, self._msg(m.Bid, to=i, round=msg.round, delta_j=_wire(delta),
                              has_alternative=alt is not None, alternative=list(alt or ()),
                              idle=self.status == Status.IDLE, balance=self.balance))]

    def _on_decision(self, msg: m.Decision) -> list[Envelope]:
        alt = self._bids.pop((msg.tick, msg.sender, msg.round), None)
        self.balance += msg.payment
        if msg.other_yields and alt is not None:
            return [self._commit(alt, version=msg.version)]
        return []

    def _on_restore(self, msg: m.Restore) -> list[Envelope]:
        return [self._commit(msg.actions, version=msg.version)]

    def _on_levy(self, msg: m.Levy) -> list[Envelope]:
        if msg.sender != self.id:  # the planner already applied its own share
            self._apply_levy(msg.yielder, msg.delta)
        return []

    def _apply_levy(self, yielder: int, delta: int) -> None:
        if yielder == self.id:
            self.balance += society_credit(self.balance, delta, self.limits)
        else:
            self.balance -= society_debit(self.balance, society_share(delta, self.n_agents),
                                          self.limits)

    # ------------------------------------------------------------------ the planner's side
    def _on_turn(self, msg: m.Turn) -> list[Envelope]:
        self.tick = msg.tick
        self._turn_key = (msg.tick, ("turn", msg.index))
        self._partners_owed = dict(msg.expect)
        self._turn = self._plan_turn(msg.tick)
        return self._drive(None)

    def _on_bid(self, msg: m.Bid) -> list[Envelope]:
        if self._turn is None or self._asking != (msg.sender, msg.round):
            return []  # a Bid that came too late: its negotiation was already settled without it
        self._asking = None
        return self._drive(msg)

    def bid_timed_out(self) -> list[Envelope]:
        """The agent asked did not answer in time: it is a fixed obstacle for this decision."""
        if self._turn is None or self._asking is None:
            return []
        j, rnd = self._asking
        self._asking = None
        log.warning("agent %d: no bid from agent %d in round %d; treating it as an obstacle", self.id, j, rnd)
        return self._drive(m.Bid(run=self.run, tick=self.tick, sender=j, seq=0, to=self.id, round=rnd,
                                 delta_j=None, has_alternative=False, alternative=[], idle=False, balance=0.0))

    @property
    def asking(self) -> tuple[int, int] | None:
        """(agent, round) of the Offer whose Bid this agent is waiting for, if any."""
        return self._asking

    def _on_gone(self, msg: m.Gone) -> list[Envelope]:
        self.view.make_ghost(msg.agent, [self.grid.cell(x, y) for x, y in msg.cells])
        out = []
        if self._asking is not None and self._asking[0] == msg.agent:
            out.extend(self.bid_timed_out())
        if self._waiting:
            out.extend(self._resume_waiting())
        return out

    def _on_freeze(self, msg: m.Freeze) -> list[Envelope]:
        if self.view.remaining(self.id):
            return [self._commit(())]
        return []

    def _drive(self, value) -> list[Envelope]:
        out: list[Envelope] = []
        gen = self._turn
        while True:
            try:
                kind, env = gen.send(value)
            except StopIteration:
                self._turn = None
                return out
            out.append(env)
            if kind == _ASK:
                self._asking = (env[0], env[1].round)
                return out
            value = None

    def _plan_turn(self, t: int):
        cfg, view, me = self.config, self.view, self.id
        negotiations: list[m.NegotiationRecord] = []
        restores: list[int] = []
        yielded: dict[int, tuple[int, ...]] = {}
        cases: Counter[str] = Counter()
        levies = 0
        goal = self.target
        if goal is None or view.remaining(me):
            yield _SEND, (m.COORDINATOR, self._done(0, negotiations, restores, cases, 0))
            return
        route = None
        if cfg.negotiates:
            rule = RULES[cfg.policy]
            considered: list[int] = []
            cap = max(10, 2 * self.n_agents)
            it = 0
            while True:
                it += 1
                if it > cap:
                    break
                pi = self.planner.plan_around(view, me, goal, considered)
                if pi is None:
                    break
                cells = Traj.build(self.grid, me, 0, t, self.cell(), self.heading(), pi).cells
                conflicts = view.conflicting_agents(me, cells)
                if not conflicts:
                    route = pi
                    break
                # a lone conflict needs no shuffle: no generator is made for it
                shuffle = self.streams.conflict_shuffle(t, me, it) if len(conflicts) > 1 else None
                j = self.planner.prioritise(view, me, goal, considered, conflicts, len(pi), shuffle)
                delta_i = self.planner.own_cost(view, me, goal, j, len(pi))
                bid = yield _ASK, (j, self._msg(m.Offer, to=j, round=it, actions=list(pi),
                                                delta_i=_wire(delta_i), balance=self.balance,
                                                versions=self._versions(),
                                                expect=self._partners_owed.get(j, 0) + levies))
                delta_j = _unwire(bid.delta_j)
                coin = None
                if bid.has_alternative:
                    sides = Sides(delta_i, delta_j, bid.idle, self.balance, bid.balance)
                    outcome = rule(sides, cfg.tau, cfg.delta_threshold,
                                   lambda j=j, it=it: toss(self.streams.coin(t, me, j, it)))
                    other_yields, coin = outcome.other_yields, outcome.coin
                else:
                    other_yields = False
                payment = 0.0
                levy = False
                if cfg.uses_karma and bid.has_alternative and not bid.idle:
                    if cfg.payment == "peer":
                        if other_yields:
                            payment = peer_payment(self.balance, bid.balance, delta_j, self.limits)
                            self.balance -= payment
                        else:
                            payment = -peer_payment(bid.balance, self.balance, delta_i, self.limits)
                            self.balance -= payment
                    else:
                        levy = True
                new_version = view.trajectories[j].version + 1 if other_yields else 0
                self._partners_owed[j] = self._partners_owed.get(j, 0) + 1  # j counts it too
                yield _SEND, (j, self._msg(m.Decision, to=j, round=it, other_yields=other_yields,
                                           coin=coin, version=new_version, payment=payment))
                if levy:
                    yielder, d = (j, delta_j) if other_yields else (me, delta_i)
                    self._apply_levy(yielder, d)
                    levies += 1
                    yield _SEND, (ALL, self._msg(m.Levy, yielder=yielder, delta=d, round=it))
                cases[case_key(bid.idle, delta_i, bid.has_alternative, other_yields)] += 1
                negotiations.append(m.NegotiationRecord(
                    me, j, it, _wire(delta_i), bid.delta_j, bid.has_alternative, bid.idle, coin,
                    other_yields, payment))
                if other_yields:
                    if j not in yielded:
                        yielded[j] = view.remaining(j)
                    view.update(Traj.build(self.grid, j, new_version, t, view.cell(j),
                                           view.heading(j), tuple(bid.alternative)))
                else:
                    considered.append(j)
        if route is None:
            route = self.planner.token_passing(view, me, goal, step_aside=True)
        if route:
            yield _SEND, self._commit(route)
        elif yielded:
            for j, actions in yielded.items():
                version = view.trajectories[j].version + 1
                view.update(Traj.build(self.grid, j, version, t, view.cell(j), view.heading(j), actions))
                restores.append(j)
                yield _SEND, (j, self._msg(m.Restore, to=j, version=version, actions=list(actions)))
        yield _SEND, (m.COORDINATOR, self._done(len(route or ()), negotiations, restores, cases, levies))

    def _done(self, route_len, negotiations, restores, cases, levies) -> m.PlanDone:
        self.cases.update(cases)
        done = self._msg(m.PlanDone, agent=self.id, route_len=route_len, versions=self._versions(),
                         negotiations=negotiations, restores=restores, cases=dict(cases), levies=levies)
        self._answered(*self._turn_key, [(m.COORDINATOR, done)])
        return done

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


def _request_key(msg: m.Message) -> tuple | None:
    """What identifies a coordinator's request of a tick across its restarts (None: not a
    request)."""
    kind = type(msg)
    if kind is m.Tick:
        return ("tick",)
    if kind is m.Turn:
        return ("turn", msg.index)
    if kind is m.Assign:
        return ("assign", msg.task)
    if kind is m.Release:
        return ("release", msg.task)
    if kind is m.End:
        return ("end",)
    if kind is m.Freeze:
        return ("freeze",)
    if kind is m.Start:
        return ("start",)
    return None
