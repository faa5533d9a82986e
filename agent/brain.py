"""The agent brain: messages in, messages out, no sockets (DESIGN.md layer 3).

It alone owns its pose, route, task and Karma balance. Its planning turn is the engine's
Algorithm 1 (:func:`engine.turn.plan_turn`); the brain only turns the turn's requests into
messages and the answers back into values, so the same brain runs over an in-memory bus or
over Zenoh.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Generator

import msgspec

from karma_dmapf.engine import karma
from karma_dmapf.engine.astar import min_time
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.reservations import Trajectory as Traj
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.engine.steps import STEP_ORDERS
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.engine.turn import SILENT, Ask, Bid, Rules, Settled, TurnOutcome, bid_for, decide, plan_turn
from karma_dmapf.engine.types import INF, Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import Refusals
from karma_dmapf.protocol.messages import ALL, COORDINATOR, COUNTED, Envelope

log = logging.getLogger(__name__)


def _wire(delta: int) -> int | None:
    return None if delta == INF else delta


def _unwire(delta: int | None) -> int:
    return INF if delta is None else delta


#: What identifies a coordinator's request within its tick, across the coordinator's restarts.
_REQUEST_KEYS: dict[type, Callable[[m.Message], tuple]] = {
    m.Start: lambda msg: ("start",),
    m.Tick: lambda msg: ("tick",),
    m.Release: lambda msg: ("release", msg.task),
    m.Assign: lambda msg: ("assign", msg.task),
    m.Turn: lambda msg: ("turn", msg.index),
    m.Freeze: lambda msg: ("freeze",),
    m.End: lambda msg: ("end",),
}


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
                               exact=config.exact_planner, wide_parking=config.make_way,
                               strict_swaps=config.strict_swaps)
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
        self.cases: Counter[str] = Counter()
        self.finished = False  # the coordinator has the result: the agent may leave
        self.wire_stats: dict[str, int] = {}  # transport counters for the final Report (runtime)
        # A Turn or an Offer that needs trajectories or orders this agent has not seen yet waits
        # here until they arrive (over a network nothing orders messages of different senders).
        self._waiting: list[m.Message] = []
        self._got: Counter[int] = Counter()  # per tick: counted messages received
        # Requests of the coordinator seen so far, and the answers given to them: a restarted
        # coordinator runs the interrupted tick again, and a request seen before is answered
        # as it was then (never executed twice, never counted twice for ``expect``).
        self._requests: dict[int, dict[tuple, list[Envelope]]] = {}  # tick -> key -> answers
        # the planner's side of a turn
        self._turn: Generator | None = None
        self._turn_key: tuple | None = None
        self._turn_expect: list[int] = []  # what each agent has been sent this tick before the turn
        self._sent: Counter[int] = Counter()  # counted messages this turn sent, per destination
        self._committed: dict[int, int] = {}  # agent -> the version of its route this turn committed
        self._asking: tuple[int, int] | None = None  # (agent, round) whose Bid the turn awaits
        # the other side: bids given, settled when their Decision comes
        self._offers: dict[tuple[int, int, int], tuple[m.Offer, Bid, tuple]] = {}  # (tick, planner, round)
        self._settled: set[tuple[int, int, int]] = set()
        self._gave_way: dict[tuple[int, int], tuple[int, ...]] = {}  # (tick, planner) -> the route given up
        self._levies: set[tuple[int, int, int]] = set()  # (tick, planner, round) of the levies taken
        if config.tasks == "lifelong":  # a goal is any free cell (a host may give any)
            self._stations = (frozenset(self.grid.spawn_cells),) * 2
        else:
            self._stations = frozenset(self.grid.pickup_cells), frozenset(self.grid.delivery_cells)
        #: messages this brain turned away because they contradict what it knows
        self.refusals = Refusals(f"agent {agent_id}")

    # ------------------------------------------------------------------ helpers
    def _msg(self, cls, **kw) -> m.Message:
        self.seq += 1
        return cls(run=self.run, tick=self.tick, sender=self.id, seq=self.seq, **kw)

    def _send(self, dest: int, cls, **kw) -> Envelope:
        """A message of this turn, counted for the receivers' ``expect`` when its kind is."""
        if cls in COUNTED:
            self._sent[dest] += 1
        return dest, self._msg(cls, **kw)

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

    def _commit(self, actions, version: int | None = None) -> Envelope:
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
            return self._msg(m.Trajectory, **fields)
        return m.Trajectory(run=self.run, tick=self.tick, sender=self.id, seq=0, **fields)

    def _versions(self) -> list[int]:
        return self.view.versions(self.config.agents)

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
            self._on_trajectory(msg)
            return self._resume_waiting() if self._waiting else []
        handler = self._HANDLERS.get(kind)
        if handler is None:
            return []
        if not self.tick - 1 <= msg.tick <= self.tick + 1 and kind is not m.Start:
            return self._refuse(msg, "tick", f"tick {msg.tick} while this agent is at tick {self.tick}")
        request = _REQUEST_KEYS.get(kind)
        if request is not None:
            key = request(msg)
            seen = self._requests.setdefault(msg.tick, {})
            if key in seen:
                return self._replay(seen[key])
        vet = _VET.get(kind)
        if vet is not None:
            wrong = vet(self, msg)
            if wrong is not None:
                return self._refuse(msg, *wrong)
        if request is not None:
            seen[key] = []
        if kind in COUNTED and msg.sender != self.id:
            self._got[msg.tick] += 1
        if not self._ready(msg):
            self._waiting.append(msg)
            return []
        out = handler(self, msg)
        if self._waiting and kind in COUNTED:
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
        return m.entry(msg.expect, self.id)

    def missing(self, versions: list[int]) -> list[int]:
        """Agents whose trajectory this agent holds in an older version than the fleet vector
        ``versions`` says."""
        mine = self._versions()
        if versions is mine or versions == mine:  # the common case, a sender with the same view
            return []
        trajs, ghosts = self.view.trajectories, self.view.ghosts
        return [a for a, v in enumerate(versions, 1)
                if v and a != self.id and a not in ghosts and (a not in trajs or trajs[a].version < v)]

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

    # ------------------------------------------------------------------ the coordinator's orders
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
        if known is not None and msg.version == known.version + 1:
            # the next route of an agent starts where its last one has it at that tick
            if msg.t0 < known.t0 or (known.cells[known.offset(msg.t0)], known.heads[known.offset(msg.t0)]) != \
                    (self.grid.cell(msg.x, msg.y), msg.heading):
                self._refuse(msg, "route", f"agent {msg.agent}'s route {msg.version} does not start where "
                             f"route {known.version} has it at tick {msg.t0}")
                return
        self.view.update(Traj.build(self.grid, msg.agent, msg.version, msg.t0,
                                    self.grid.cell(msg.x, msg.y), msg.heading, msg.actions))

    def _on_tick(self, msg: m.Tick) -> list[Envelope]:
        t = msg.tick
        self.tick = t
        self.view.set_tick(t)
        if (msg.claims or self.view.claims) and msg.claims is not self.view.claims_from:
            # (the simulator's agents share one view and get one Tick: its claims are read once)
            self.view.set_claims({c.agent: tuple(self.grid.cell(x, y) for x, y in c.cells) for c in msg.claims})
            self.view.claims_from = msg.claims
        if len(self._requests) > 2:  # a resumed run goes back one tick at most
            for old in [k for k in self._requests if k < t - 1]:
                del self._requests[old]
        # (their keys hold the tick: old ones are harmless, and forgotten in bulk)
        if len(self._settled) + len(self._offers) + len(self._gave_way) + len(self._levies) > 256:
            self._forget_negotiations_before(t - 1)
        tr = self.view.trajectories[self.id]
        k = tr.offset(t)
        cell, heading, remaining = tr.cells[k], tr.heads[k], tr.n - k
        picked, min_task = None, 0
        if self.status == Status.PICKUP and cell == self.pickup and (remaining == 0 or self.order.pickup_in_passing):
            picked, min_task = self.task, self._pick_up()
        at_delivery = self.status == Status.CARRY and cell == self.delivery
        x, y = self.grid.xy(cell)
        return self._answered(t, ("tick",), [(COORDINATOR, self._msg(
            m.State, x=x, y=y, heading=heading, status=int(self.status), task=self.task,
            remaining=remaining, balance=self.balance, version=self.version,
            at_delivery=at_delivery, picked=picked, min_task=min_task,
            astar_calls=self.planner.calls))])

    def _forget_negotiations_before(self, tick: int) -> None:
        self._settled = {k for k in self._settled if k[0] >= tick}
        for old in [k for k in self._offers if k[0] < tick]:
            del self._offers[old]  # a planner that never decided (it stopped)
        self._gave_way = {k: v for k, v in self._gave_way.items() if k[0] >= tick}
        self._levies = {k for k in self._levies if k[0] >= tick}

    def _on_release(self, msg: m.Release) -> list[Envelope]:
        self.status, self.task, self.pickup, self.delivery = Status.IDLE, None, -1, -1
        self.balance = self.rules.credited(self.balance, msg.delay)
        return []

    def _on_assign(self, msg: m.Assign) -> list[Envelope]:
        self.task = msg.task
        self.pickup = self.grid.cell(msg.pickup_x, msg.pickup_y)
        self.delivery = self.grid.cell(msg.delivery_x, msg.delivery_y)
        if self.cell() == self.pickup and self.order.pickup_on_assign:
            min_task = self._pick_up()
            ack = self._msg(m.AssignAck, task=msg.task, status=int(self.status), min_pickup=0,
                            picked=True, min_task=min_task)
        else:
            self.status = Status.PICKUP
            ack = self._msg(m.AssignAck, task=msg.task, status=int(self.status),
                            min_pickup=min_time(self.grid, *self.view.pose(self.id), self.pickup),
                            picked=False, min_task=0)
        return self._answered(msg.tick, ("assign", msg.task), [(COORDINATOR, ack)])

    def _on_end(self, msg: m.End) -> list[Envelope]:
        self.tick = msg.tick
        return self._answered(msg.tick, ("end",), [(COORDINATOR, self._msg(
            m.Report, astar_calls=self.planner.calls, balance=self.balance, wire=dict(self.wire_stats)))])

    def _on_finished(self, msg: m.Finished) -> list[Envelope]:
        self.finished = True
        return []

    def _on_gone(self, msg: m.Gone) -> list[Envelope]:
        cells = [self.grid.cell(x, y) for x, y in msg.cells]
        if msg.agent in self.view.trajectories and msg.agent != self.id:
            here = self.view.cell(msg.agent)
            if here not in cells:
                # Our pictures of the stopped robot differ (a forged route reached one of us):
                # refusing the Gone would keep negotiating with a robot that never answers, so
                # it is taken out all the same, blocking where the coordinator and we saw it.
                self.refusals.refuse("Gone", msg.sender, "cells", f"agent {msg.agent} stands elsewhere than "
                                     f"{msg.cells}; blocked there too")
                cells.append(here)
        self.view.make_ghost(msg.agent, cells)  # more cells join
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

    # ------------------------------------------------------------------ the other side
    def _on_offer(self, msg: m.Offer) -> list[Envelope]:
        """j's side: Δ_j and an alternative avoiding the planner's path."""
        key = (msg.tick, msg.sender, msg.round)
        if msg.sender not in self.view.trajectories:
            return self._refuse(msg, "sender", f"agent {msg.sender} is not in this agent's view")
        if self._turn is not None:
            return self._refuse(msg, "busy", "an offer while this agent plans its own turn")
        if key in self._offers or key in self._settled:
            return self._refuse(msg, "repeat", f"a second offer for round {msg.round}")
        bid = bid_for(self.view, self.planner, self.id, self.planning_goal(), msg.sender, msg.actions,
                      self.status == Status.IDLE, self.balance)
        # the route this agent would give up (the simulator's shared view has changed by the decision)
        self._offers[key] = (msg, bid, self.view.remaining(self.id))
        return [(msg.sender, self._msg(m.Bid, to=msg.sender, round=msg.round, delta_j=_wire(bid.delta_j),
                                       has_alternative=bid.alternative is not None,
                                       alternative=list(bid.alternative or ()), idle=bid.idle,
                                       balance=bid.balance))]

    def _on_decision(self, msg: m.Decision) -> list[Envelope]:
        """Settle the negotiation from the Offer, this agent's Bid and the verdict, as the
        planner did; adopt the alternative if this agent gave way."""
        key = (msg.tick, msg.sender, msg.round)
        asked = self._offers.pop(key, None)
        if asked is None:
            return self._refuse(msg, "decision", f"no bid of this agent in round {msg.round}")
        offer, bid, route = asked
        self._settled.add(key)
        if not msg.heard:
            return []  # the planner decided without this bid (it came too late): nothing changes
        settled = self._verdict(offer, bid, msg)
        transfers = settled.transfers
        if (settled.record.other_yields, settled.record.coin, settled.record.payment) != \
                (msg.other_yields, msg.coin, msg.payment):
            self._refuse(msg, "rule", f"{msg.other_yields}/{msg.coin}/{msg.payment} where the rule gives "
                         f"{settled.record.other_yields}/{settled.record.coin}/{settled.record.payment}")
            # give way if told to (safety first), but move no Karma the rule does not move
            transfers = () if settled.record.other_yields != msg.other_yields else transfers
        self.balance = karma.apply(self.id, self.balance, transfers, self.rules.limits, self.rules.n_agents)
        if msg.other_yields and bid.alternative is not None:
            self._gave_way.setdefault((msg.tick, msg.sender), route)
            return [self._commit(bid.alternative, version=msg.version)]
        return []

    def _verdict(self, offer: m.Offer, bid: Bid, msg: m.Decision) -> Settled:
        """What the planner's decision must be: the rule applied to the Offer, this agent's Bid
        and the keyed coin (the reference mode's one generator is not drawn from twice: there the
        planner's coin is taken as it came)."""
        streams = self.streams
        if streams.mode == "reference":
            coin = msg.coin

            class _Told:  # the tossed coin, as the planner says it fell
                @staticmethod
                def coin(*_):
                    return _Fixed(coin)
            streams = _Told
        return decide(self.rules, streams, msg.tick, msg.sender, self.id, msg.round, _unwire(offer.delta_i),
                      offer.balance, bid, msg.version)

    def _on_restore(self, msg: m.Restore) -> list[Envelope]:
        given_up = self._gave_way.pop((msg.tick, msg.sender), None)
        if given_up is None or tuple(msg.actions) != given_up:
            return self._refuse(msg, "restore", f"agent {msg.sender} restores a route this agent did not give it")
        return [self._commit(given_up, version=msg.version)]

    def _on_levy(self, msg: m.Levy) -> list[Envelope]:
        # the two parties settled the levy with their negotiation; everyone else does it now
        key = (msg.tick, msg.sender, msg.round)
        if not (self.rules.policy.uses_karma and self.rules.payment == "society"):
            return self._refuse(msg, "levy", "a levy in a run without pay-to-society")
        if key in self._levies:
            return self._refuse(msg, "repeat", f"a second levy for round {msg.round}")
        self._levies.add(key)
        if key not in self._settled and key not in self._offers:
            self.balance = karma.apply(self.id, self.balance, (karma.Levy(msg.yielder, msg.delta),),
                                       self.rules.limits, self.rules.n_agents)
        return []

    # ------------------------------------------------------------------ the planner's side
    def _on_turn(self, msg: m.Turn) -> list[Envelope]:
        self.tick = msg.tick
        self._turn_key = ("turn", msg.index)
        self._turn_expect = msg.expect
        self._sent = Counter()
        self._committed = {}
        goal = self.planning_goal()
        if goal is None or self.view.remaining(self.id):
            return self._finish_turn(TurnOutcome(()))  # nothing to plan: a kept or leftover route
        self._turn = plan_turn(self.view, self.planner, self.streams, self.rules, self.id, goal, msg.tick,
                               self.balance)
        return self._drive(None)

    def _on_bid(self, msg: m.Bid) -> list[Envelope]:
        if self._turn is None or self._asking != (msg.sender, msg.round):
            return []  # a Bid that came too late: its negotiation was already settled without it
        self._asking = None
        alternative = tuple(msg.alternative) if msg.has_alternative else None
        return self._drive(Bid(_unwire(msg.delta_j), alternative, msg.idle, msg.balance))

    def bid_timed_out(self) -> list[Envelope]:
        """The agent asked did not answer in time: it is a fixed obstacle for this decision."""
        if self._turn is None or self._asking is None:
            return []
        j, rnd = self._asking
        self._asking = None
        log.warning("agent %d: no bid from agent %d in round %d; treating it as an obstacle", self.id, j, rnd)
        return self._drive(SILENT)

    @property
    def asking(self) -> tuple[int, int] | None:
        """(agent, round) of the Offer whose Bid this agent is waiting for, if any."""
        return self._asking

    def _drive(self, answer: Bid | None) -> list[Envelope]:
        """Run the turn until it needs a Bid or ends; the messages its requests make."""
        out: list[Envelope] = []
        heard = answer is not SILENT  # the decision that follows uses the partner's own bid
        while True:
            try:
                event = self._turn.send(answer)
            except StopIteration as stop:
                self._turn = None
                out.extend(self._finish_turn(stop.value))
                return out
            answer = None
            if type(event) is Ask:
                out.append(self._offer(event))
                self._asking = (event.partner, event.round)
                return out
            out.extend(self._decision(event, heard))

    def _offer(self, ask: Ask) -> Envelope:
        j = ask.partner
        expect = m.entry(self._turn_expect, j) + self._sent[j] + self._sent[ALL]
        return self._send(j, m.Offer, to=j, round=ask.round, actions=list(ask.route), delta_i=_wire(ask.delta_i),
                          balance=ask.balance, versions=self._versions(), expect=expect)

    def _decision(self, settled: Settled, heard: bool) -> list[Envelope]:
        n = settled.record
        self.balance = settled.balance
        out = [self._send(n.other, m.Decision, to=n.other, round=n.round, other_yields=n.other_yields, coin=n.coin,
                          version=settled.version, payment=n.payment, heard=heard)]
        if n.other_yields:
            self._committed[n.other] = settled.version
        for t in settled.transfers:
            if isinstance(t, karma.Levy):  # everyone else learns of it from the broadcast
                out.append(self._send(ALL, m.Levy, yielder=t.yielder, delta=t.delta, round=n.round))
        return out

    def _finish_turn(self, outcome: TurnOutcome) -> list[Envelope]:
        out: list[Envelope] = []
        if outcome.route:
            out.append(self._commit(outcome.route))
            self._committed[self.id] = self.version
        for j, version, actions in outcome.restored:
            out.append(self._send(j, m.Restore, to=j, version=version, actions=list(actions)))
            self._committed[j] = version
        cases = Counter(n.case() for n in outcome.negotiations) if outcome.negotiations else {}
        if cases:
            self.cases.update(cases)
        done = self._msg(m.PlanDone, agent=self.id, route_len=len(outcome.route),
                         versions=sorted(self._committed.items()),
                         negotiations=outcome.negotiations, restores=[j for j, _, _ in outcome.restored],
                         cases=dict(cases), delivered=sorted(self._sent.items()))
        out.append((COORDINATOR, done))
        self._answered(self.tick, self._turn_key, [(COORDINATOR, done)])
        return out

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


class _Fixed:
    """A 'generator' whose one draw is a coin already tossed (see ``AgentBrain._verdict``)."""

    def __init__(self, value: bool | None) -> None:
        self.value = value

    def choice(self, options):
        return options[0] if self.value else options[1]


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
    if brain._turn is not None:
        return "turn", "a turn while another one is under way"
    return None


_VET = {m.Start: _vet_start, m.Assign: _vet_assign, m.Release: _vet_release, m.Turn: _vet_turn}
