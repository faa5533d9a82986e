"""The coordinator's audit: nothing that changes the world or the result is taken on one
party's word when the coordinator can check it (DESIGN.md "Trust", the authenticated liar).

The coordinator knows every committed route, every task and who holds it, and it overhears
every negotiation (an agent publishes under its own key, so the coordinator hears the very bytes
the partner hears). So it can say what each message must contain:

* a State: the pose, heading, remaining actions and route version the agent's committed route
  puts it in; its status, task, pickup and delivery as the task books have them; its balance as
  the Karma ledger has it;
* an AssignAck: the unobstructed times and the pickup that the pose at assignment gives;
* a PlanDone: the counted messages the turn really sent;
* each Decision: the policy's rule applied to the Offer, the partner's Bid, the ledger's
  balances and the keyed coin; each Levy: a decision that called for it;
* the final Report: the ledger's balance, and at least the A* calls already reported.

A contradiction is a fault of that agent, which the coordinator then handles like a stopped one.
The ledger replays every transfer in the order the agents applied them, so honest agents always
agree with it to the last bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from karma_dmapf.engine import karma
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Trajectory
from karma_dmapf.engine.search import min_time
from karma_dmapf.engine.steps import StepOrder
from karma_dmapf.engine.tasks import TaskRecord
from karma_dmapf.engine.turn import Bid, Rules, decide
from karma_dmapf.engine.types import INF, Status
from karma_dmapf.protocol import messages as m


@dataclass(frozen=True, slots=True)
class Fault:
    """A contradiction found in what an agent said."""

    agent: int
    tick: int
    reason: str  # a short word: route, pose, status, ack, turn, rule, balance, levy, report
    detail: str


def _unwire(delta: int | None) -> int:
    return INF if delta is None else delta


class Routes:
    """The committed routes the coordinator knows, as trajectories (each version built once)."""

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        self._built: dict[int, Trajectory] = {}

    def of(self, traj: m.Trajectory) -> Trajectory:
        """The route a Trajectory message describes."""
        known = self._built.get(traj.agent)
        if known is None or known.version != traj.version or known.t0 != traj.t0:
            known = self._built[traj.agent] = Trajectory.build(
                self.grid, traj.agent, traj.version, traj.t0, self.grid.cell(traj.x, traj.y), traj.heading,
                traj.actions)
        return known


class Credit(NamedTuple):
    """A delivery's delay credit in the ledger's log of a tick."""

    agent: int
    delay: int


class Auditor:
    """Checks the agents' messages against the coordinator's books, and keeps the Karma ledger."""

    def __init__(self, grid: Grid, order: StepOrder, rules: Rules, streams, initial_karma: float,
                 ledger: dict[int, float], routes: Routes) -> None:
        self.grid, self.order, self.rules, self.streams, self.routes = grid, order, rules, streams, routes
        self.initial = float(initial_karma)
        self.ledger = ledger  # the coordinator's state owns it (a resumed coordinator gets it back)
        self.log: list[m.Message] = []  # this tick's overheard negotiation messages, in arrival order
        #: a tick a restarted coordinator runs again: the negotiations its predecessor heard are lost,
        #: so what that tick's turns say they sent is taken as said, and the ledger starts anew from
        #: the balances the agents report next
        self.unheard: int | None = None
        self.reanchor = False
        self.sent: dict[int, dict[int, int]] = {}  # counted messages each agent sent this turn, per destination

    # ------------------------------------------------------------------ routes
    def check_route(self, traj: m.Trajectory, last: m.Trajectory | None, tick: int,
                    placed: tuple[int, int, int] | None = None) -> tuple[str, str] | None:
        """A new route, whatever its version, must start no later than now where the agent's last
        one has it at that tick (its first one: on the pose it was placed on, ``placed``)."""
        # Only the continuity of every route holds a robot to legal moves: checking it for the next
        # version alone let an insider skip one and start anywhere (issue 25).
        here = (self.grid.cell(traj.x, traj.y), traj.heading)
        said = f"route {traj.version} starts at ({traj.x}, {traj.y}, {traj.heading}) at tick {traj.t0}"
        if traj.t0 > tick:  # a later start would put the robot there at once
            return "route", f"{said}, after tick {tick}"
        if last is None:
            if placed is None or here == (self.grid.cell(placed[0], placed[1]), placed[2]):
                return None
            return "route", f"{said}, where the robot was placed at {placed}"
        tr = self.routes.of(last)
        k = tr.offset(traj.t0)
        if traj.t0 < last.t0 or (tr.cells[k], tr.heads[k]) != here:
            x, y = self.grid.xy(tr.cells[k])
            return "route", f"{said}, where route {last.version} has ({x}, {y}, {tr.heads[k]})"
        return None

    def check_state(self, st: m.State, traj: m.Trajectory | None, task: TaskRecord | None,
                    status: int) -> tuple[str, str] | None:
        """What is wrong with a State (None: it is what the books say), given the agent's
        committed route, the task it holds and its status before this tick's action."""
        if traj is None:
            return None  # nothing committed yet to hold it to
        tr = self.routes.of(traj)
        k = tr.offset(st.tick)
        cell, heading, remaining = tr.cells[k], tr.heads[k], tr.n - k
        if (self.grid.cell(st.x, st.y), st.heading, st.remaining, st.version) != (cell, heading, remaining,
                                                                                     tr.version):
            x, y = self.grid.xy(cell)
            return "pose", (f"({st.x}, {st.y}, {st.heading}) with {st.remaining} actions left on route {st.version}"
                            f" where route {tr.version} has ({x}, {y}, {heading}) with {remaining}")
        want = self._status_after(status, task, cell, heading, remaining)
        have = (st.status, st.task, st.picked, st.min_task, st.at_delivery)
        if have != want:
            return "status", f"status, task, pickup, min task, delivered {have} where the books say {want}"
        return None

    def _status_after(self, status: int, task: TaskRecord | None, cell: int, heading: int, remaining: int):
        picked, min_task = None, 0
        if task is not None and status == Status.PICKUP and cell == task.pickup and (
                remaining == 0 or self.order.pickup_in_passing):
            status, picked = Status.CARRY, task.id
            min_task = min_time(self.grid, cell, heading, task.delivery)
        at_delivery = task is not None and status == Status.CARRY and cell == task.delivery
        return int(status), None if task is None else task.id, picked, min_task, at_delivery

    def check_ack(self, ack: m.AssignAck, st: m.State, task: TaskRecord) -> tuple[str, str] | None:
        """What is wrong with an AssignAck, given the pose the agent was assigned at."""
        cell, heading = self.grid.cell(st.x, st.y), st.heading
        if cell == task.pickup and self.order.pickup_on_assign:
            want = (int(Status.CARRY), 0, True, min_time(self.grid, cell, heading, task.delivery))
        else:
            want = (int(Status.PICKUP), min_time(self.grid, cell, heading, task.pickup), False, 0)
        have = (ack.status, ack.min_pickup, ack.picked, ack.min_task)
        return None if have == want else ("ack", f"status, min pickup, picked, min task {have}; the pose gives {want}")

    # ------------------------------------------------------------------ what a turn sent
    def overhear(self, msg: m.Message) -> None:
        """A negotiation message or levy between agents (the coordinator hears it as sent)."""
        if type(msg) in m.COUNTED:
            dest = m.ALL if type(msg) is m.Levy else msg.to
            per = self.sent.setdefault(msg.sender, {})
            per[dest] = per.get(dest, 0) + 1
        self.log.append(msg)

    def heard_all(self, done: m.PlanDone) -> bool:
        """Whether every counted message a turn says it sent has been overheard (over a network
        they may come after the PlanDone: a turn is booked only once they are in)."""
        if done.tick == self.unheard:
            return True
        heard = self.sent.get(done.sender, {})
        return all(heard.get(dest, 0) >= n for dest, n in done.delivered)

    def sent_by(self, done: m.PlanDone) -> tuple[list[tuple[int, int]], tuple[str, str] | None]:
        """The counted messages a turn really sent (they make the next Tick's ``expect``: a count
        taken on the planner's word could stall the world), and what is wrong with its report."""
        heard = self.sent.pop(done.sender, {})
        if done.tick == self.unheard:
            return list(done.delivered), None
        if dict(done.delivered) != heard:
            return sorted(heard.items()), ("turn", f"it reports sending {dict(done.delivered)}, "
                                                   f"the coordinator heard {heard}")
        return sorted(heard.items()), None

    # ------------------------------------------------------------------ the ledger
    def credit(self, agent: int, delay: int) -> None:
        """A delivery's delay credit, booked in the order of this tick's negotiations (a payment
        clipped at a balance limit depends on what came first)."""
        if self.rules.delay_credit:
            self.log.append(Credit(agent, delay))

    def keep_only(self, live: set[int]) -> None:
        """Forget what agents that are no longer live said this tick, and their credits."""
        self.log = [msg for msg in self.log if (msg.agent if type(msg) is Credit else msg.sender) in live]

    def picked_up(self, agent: int) -> None:
        """A pickup: under a resetting policy the balance returns to its initial value."""
        if self.rules.policy.resets_on_pickup:
            self.ledger[agent] = self.initial

    def missing_bids(self, live: set[int]) -> list[tuple[int, int, int]]:
        """(planner, partner, round) of this tick's decisions on a bid of a live partner that the
        coordinator has not heard yet (messages of different senders may overtake each other)."""
        bids = {(b.to, b.sender, b.round) for b in self.log if type(b) is m.Bid}
        return [(d.sender, d.to, d.round) for d in self.log if type(d) is m.Decision and d.heard
                and d.tick != self.unheard and d.to in live and (d.sender, d.to, d.round) not in bids]

    def close_tick(self, tick: int, live: set[int]) -> list[Fault]:
        """Replay the tick's negotiations into the ledger, in the order they were decided; the
        faults found on the way."""
        log, self.log, self.sent = self.log, [], {}
        if tick == self.unheard:
            self.reanchor = True
            return []
        offers, bids, faults = {}, {}, []
        parties: set[tuple[int, int]] = set()  # (planner, round) of every negotiation: its levy is settled
        levied = {(msg.sender, msg.round) for msg in log if type(msg) is m.Levy}
        for msg in log:
            kind = type(msg)
            if kind is m.Offer:
                offers[(msg.sender, msg.to, msg.round)] = msg
                parties.add((msg.sender, msg.round))
            elif kind is m.Bid:
                bids[(msg.to, msg.sender, msg.round)] = msg
        for msg in log:
            if type(msg) is m.Decision:
                faults.extend(self._settle(msg, offers, bids, live, levied))
            elif type(msg) is Credit:
                if msg.agent in self.ledger:
                    self.ledger[msg.agent] = self.rules.credited(self.ledger[msg.agent], msg.delay)
            elif type(msg) is m.Levy and (msg.sender, msg.round) not in parties:
                faults.append(Fault(msg.sender, msg.tick, "levy", f"a levy in round {msg.round} with no negotiation"))
                if self.rules.policy.uses_karma and self.rules.payment == "society":  # as the agents take it
                    self._levy(karma.Levy(msg.yielder, msg.delta), live, (msg.sender,))
        return faults

    def _settle(self, d: m.Decision, offers: dict, bids: dict, live: set[int], levied: set) -> list[Fault]:
        i, j, tick = d.sender, d.to, d.tick
        offer, bid = offers.get((i, j, d.round)), bids.get((i, j, d.round))
        if offer is None:
            return [Fault(i, tick, "rule", f"a decision in round {d.round} without an offer")]
        if not d.heard:
            return []
        if bid is None:
            return [] if j not in live else [Fault(i, tick, "rule", f"a decision on a bid agent {j} never sent")]
        faults = []
        for who, said in ((i, offer.balance), (j, bid.balance)):
            if said != self.ledger.get(who):
                faults.append(Fault(who, tick, "balance",
                                    f"it bargains with {said}, the ledger has {self.ledger.get(who)}"))
        alternative = tuple(bid.alternative) if bid.has_alternative else None
        settled = decide(self.rules, self.streams, tick, i, j, d.round, _unwire(offer.delta_i), self.ledger[i],
                         Bid(_unwire(bid.delta_j), alternative, bid.idle, self.ledger[j]), d.version)
        rec = settled.record
        transfers = settled.transfers
        if (rec.other_yields, rec.coin, rec.payment) != (d.other_yields, d.coin, d.payment):
            faults.append(Fault(i, tick, "rule", f"decided {d.other_yields}/{d.coin}/{d.payment}, the rule gives "
                                                 f"{rec.other_yields}/{rec.coin}/{rec.payment}"))
            transfers = () if rec.other_yields != d.other_yields else transfers  # as the partner settles it
        for t in transfers:
            if isinstance(t, karma.Levy):
                if (i, d.round) in levied:
                    self._levy(t, live, ())
                else:  # nobody but the two parties heard of it
                    faults.append(Fault(i, tick, "levy", f"no levy broadcast for round {d.round}"))
                    self._levy(t, {i, j} & live, ())
            else:
                for a in (t.payer, t.payee):
                    self.ledger[a] = t.change(a, self.ledger[a], self.rules.limits, self.rules.n_agents)
        return faults

    def _levy(self, levy: karma.Levy, live: set[int], not_paying: tuple[int, ...]) -> None:
        for a in live:
            if a not in not_paying:
                self.ledger[a] = levy.change(a, self.ledger[a], self.rules.limits, self.rules.n_agents)

    def check_balance(self, agent: int, balance: float) -> tuple[str, str] | None:
        """A reported balance against the ledger."""
        if self.reanchor:
            self.ledger[agent] = balance
            return None
        want = self.ledger.get(agent)
        return None if balance == want else ("balance", f"it reports {balance}, the ledger has {want}")
