"""Algorithm 1: one planner's turn, and the other side's bid (MODEL.md §10; DESIGN.md
"Algorithm 1 over the wire").

:func:`plan_turn` is the paper's loop as a generator. It yields an :class:`Ask` when it needs the
partner's bid (and is sent the :class:`Bid` back), and a :class:`Settled` after each decision
(the Decision must reach the partner before the next Offer goes out); it returns the turn's
:class:`TurnOutcome`. It reads and updates only the planner's view of the world and sends
nothing: the agent brain turns requests into messages and answers into values.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field
from typing import NamedTuple

from karma_dmapf.engine import karma
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.policies import POLICIES, Policy, Sides, Terms, Verdict
from karma_dmapf.engine.reservations import Trajectory, TrajectoryView
from karma_dmapf.engine.results import NegotiationRecord
from karma_dmapf.engine.streams import toss
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.engine.types import INF


@dataclass(frozen=True, slots=True)
class Rules:
    """What a negotiation follows: the policy, its parameters and the payment rule."""

    policy: Policy
    terms: Terms
    payment: str
    limits: karma.Limits
    n_agents: int
    idle_yields: bool = False  # make way's: engine.traffic.rules.Traffic.idle_yields
    delay_credit: float = 0.0  # Karma per tick of a delivered task's delay (Karma policies only)

    @classmethod
    def of(cls, config: SimConfig) -> Rules:
        """The rules of a run."""
        policy = POLICIES[config.policy]
        return cls(policy, Terms(config.tau, config.delta_threshold), config.payment,
                   karma.Limits(config.min_balance, config.max_balance), config.agents,
                   Traffic.of(config).idle_yields,
                   config.delay_credit if policy.uses_karma else 0.0)

    def credited(self, balance: float, delay: int) -> float:
        """A balance after a delivered task's delay credit (unchanged without one)."""
        if not self.delay_credit:
            return balance
        return karma.delay_credit(balance, delay, self.delay_credit, self.limits)

    @property
    def rule(self):
        """The decision rule of a negotiation (None: planners never negotiate). With make_way an
        idle robot that has somewhere to park always makes way, and token passing asks too."""
        return making_way(self.policy.rule) if self.idle_yields else self.policy.rule


def making_way(rule):
    """A rule under make_way: an idle partner (with an alternative: a parking route) yields;
    otherwise the policy's own rule decides (token passing: a busy partner never yields)."""
    def rule_making_way(s: Sides, terms: Terms, coin) -> Verdict:
        if s.j_idle:
            return Verdict(True)
        return Verdict(False) if rule is None else rule(s, terms, coin)

    return rule_making_way


class Ask(NamedTuple):
    """The planner asks agent ``partner`` for its bid against the planner's path (an Offer)."""

    partner: int
    round: int
    route: tuple[int, ...]  # π, the planner's candidate route
    delta_i: int  # the planner's cost to change (INF: it cannot avoid the partner)
    balance: float


class Bid(NamedTuple):
    """The partner's answer: its cost to change and the alternative it would take."""

    delta_j: int  # INF when it has no alternative
    alternative: tuple[int, ...] | None
    idle: bool
    balance: float


#: The bid of a partner that did not answer in time: a fixed obstacle for that decision.
SILENT = Bid(INF, None, False, 0.0)


class Settled(NamedTuple):
    """One decided negotiation: the record, the Karma it moves, the version of the yielder's route."""

    record: NegotiationRecord
    transfers: tuple[karma.Transfer, ...]
    version: int  # the version the partner's alternative gets (0: the partner keeps its route)
    balance: float = 0.0  # the planner's balance after the transfers


@dataclass
class TurnOutcome:
    """What a turn ended with."""

    route: tuple[int, ...]  # the planner's new route (empty: it found none and holds still)
    negotiations: list[NegotiationRecord] = field(default_factory=list)
    restored: list[tuple[int, int, tuple[int, ...]]] = field(default_factory=list)  # (agent, version, actions)


def _wire(delta: int) -> int | None:
    return None if delta == INF else delta


def plan_turn(view: TrajectoryView, planner: Planner, streams, rules: Rules, me: int, goal: int, tick: int,
              balance: float) -> Generator[Ask | Settled, Bid | None, TurnOutcome]:
    """Planner ``me``'s turn towards ``goal``: negotiate each top conflict with its one agent,
    fall back to token passing (and a busy step aside), restore the yielders if nothing works."""
    grid = view.grid
    outcome = TurnOutcome(())
    yielded: dict[int, tuple[int, ...]] = {}  # agents that gave way, and the routes they had
    route = None
    if rules.rule is not None:
        considered: list[int] = []  # the agents i has agreed to plan around
        for it in range(1, max(10, 2 * rules.n_agents) + 1):
            pi = planner.plan_around(view, me, goal, considered)
            if pi is None:
                break
            conflicts = view.conflicting_agents(me, grid.replay(*view.pose(me), pi)[0])
            if not conflicts:
                route = pi
                break
            # Eq. 1: the conflict that would cost i most to avoid (a lone one needs no shuffle)
            shuffle = streams.conflict_shuffle(tick, me, it) if len(conflicts) > 1 else None
            j = planner.prioritise(view, me, goal, considered, conflicts, len(pi), shuffle)
            delta_i = planner.own_cost(view, me, goal, j, len(pi))
            bid = yield Ask(j, it, tuple(pi), delta_i, balance)
            # an agent that stopped meanwhile is an obstacle in every table already
            considered = [a for a in considered if a in view.trajectories]
            known = view.trajectories.get(j)  # gone, if j stopped while i waited for its bid
            settled = decide(rules, streams, tick, me, j, it, delta_i, balance, bid,
                             0 if known is None else known.version + 1)
            if settled.transfers:
                balance = karma.apply(me, balance, settled.transfers, rules.limits, rules.n_agents)
            outcome.negotiations.append(settled.record)
            yield settled._replace(balance=balance)
            if settled.record.other_yields:
                yielded.setdefault(j, view.remaining(j))
                view.update(Trajectory.build(grid, j, settled.version, tick, *view.pose(j),
                                             bid.alternative))
            elif known is not None:
                considered.append(j)
    if route is None:
        route = planner.token_passing(view, me, goal, step_aside=True)
    planner.turn_ended(route or ())
    if route:
        outcome.route = tuple(route)
    else:
        # the safety net (§10.3): those who gave way assumed i would leave its cell
        for j, actions in yielded.items():
            version = view.trajectories[j].version + 1
            view.update(Trajectory.build(grid, j, version, tick, *view.pose(j), actions))
            outcome.restored.append((j, version, actions))
    return outcome


def decide(rules: Rules, streams, tick: int, i: int, j: int, round_: int, delta_i: int, balance_i: float,
           bid: Bid, version: int) -> Settled:
    """The verdict of one negotiation, and the Karma it moves (§11). ``version`` is what the
    partner's alternative becomes if it yields."""
    coin = None
    if bid.alternative is None:
        other_yields = False  # nothing to yield to: no rule, no coin, no payment
    else:
        verdict = rules.rule(Sides(delta_i, bid.delta_j, bid.idle, balance_i, bid.balance), rules.terms,
                                    lambda: toss(streams.coin(tick, i, j, round_)))
        other_yields, coin = verdict.other_yields, verdict.coin
    transfers = transfers_of(rules, i, j, other_yields, delta_i, balance_i, bid)
    record = NegotiationRecord(i, j, round_, _wire(delta_i), _wire(bid.delta_j), bid.alternative is not None,
                               bid.idle, coin, other_yields, karma.paid_to_other(transfers, i, j))
    return Settled(record, transfers, version if other_yields else 0)


def transfers_of(rules: Rules, i: int, j: int, other_yields: bool, delta_i: int, balance_i: float,
                 bid: Bid) -> tuple[karma.Transfer, ...]:
    """The Karma a decided negotiation moves: only under a Karma policy, only between two busy
    agents, only when the partner had an alternative. The partner computes it the same way."""
    if not rules.policy.uses_karma or bid.alternative is None or bid.idle:
        return ()
    deal = karma.Deal(i, j, other_yields, delta_i, bid.delta_j, balance_i, bid.balance)
    return karma.settle(rules.payment, deal, rules.limits)


def bid_for(view: TrajectoryView, planner: Planner, me: int, goal: int | None, other: int, route,
            idle: bool, balance: float) -> Bid:
    """The partner's side: Δ_j and an alternative that avoids the planner's path, with the planner
    left out of the world (fix #1); an idle partner looks for a parking cell."""
    cells = view.grid.replay(*view.pose(other), route)[0]
    delta, alt = planner.cost_to_change(view, me, goal, cells, without=(other,))
    return Bid(delta, None if alt is None else tuple(alt), idle, balance)
