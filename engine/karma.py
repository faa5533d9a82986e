"""The Karma ledger: what a negotiation's outcome moves between balances (MODEL.md §11, §13).

:func:`settle` turns a decided negotiation into transfers by the run's payment rule;
:func:`apply` is the one place a balance changes. Both parties of a negotiation settle from
the same numbers (the Offer, the Bid and the verdict) and so apply the same transfers; every
other agent learns of a levy from its broadcast. :func:`delay_credit` is the one change outside
negotiations: Karma earned by the ticks of delay a delivered task took, which the coordinator
books and announces in the Release.

Adding a payment rule is an edit to this file (plus its tests): write the rule (a function of
a :class:`Deal`, the balance limits and the number of agents, returning transfers), add its
name to :data:`PaymentName` and to :data:`PAYMENTS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple, get_args

PaymentName = Literal["peer", "society", "none"]


@dataclass(frozen=True, slots=True)
class Limits:
    """Bounds on a balance (None: unbounded above; the floor defaults to 0)."""

    minimum: float = 0
    maximum: float | None = None


class Deal(NamedTuple):
    """A decided negotiation between two busy agents, as both of them saw it."""

    planner: int
    other: int
    other_yields: bool
    delta_i: int  # the planner's cost to change (finite whenever the planner yields)
    delta_j: int  # the other's cost to change (finite: it had an alternative)
    balance_i: float
    balance_j: float

    @property
    def yielder(self) -> int:
        """The agent that gave way."""
        return self.other if self.other_yields else self.planner

    @property
    def winner(self) -> int:
        """The agent that kept its way."""
        return self.planner if self.other_yields else self.other


class Payment(NamedTuple):
    """``amount`` moves from ``payer`` to ``payee``: what one loses, the other gains."""

    payer: int
    payee: int
    amount: float

    def change(self, agent: int, balance: float, limits: Limits, n_agents: int) -> float:
        """The balance of ``agent`` after this transfer."""
        if agent == self.payer:
            return balance - self.amount
        if agent == self.payee:
            return balance + self.amount
        return balance


class Levy(NamedTuple):
    """Pay-to-society: every agent but the yielder owes it an equal share of its Δ. Each payer
    pays its share as far as its floor allows; the yielder receives the whole Δ as far as its
    ceiling allows (so the levy conserves the total exactly while no limit binds)."""

    yielder: int
    delta: int

    def change(self, agent: int, balance: float, limits: Limits, n_agents: int) -> float:
        """The balance of ``agent`` after this transfer."""
        if agent == self.yielder:
            return balance + society_credit(balance, self.delta, limits)
        return balance - society_debit(balance, society_share(self.delta, n_agents), limits)


Transfer = Payment | Levy


# ---------------------------------------------------------------------- amounts
def peer_payment(winner_balance: float, yielder_balance: float, delta_yielder: int,
                 limits: Limits) -> float:
    """Eq. 6: the winner pays the yielder its (non-negative) Δ, within both balances' limits."""
    p = float(max(0, delta_yielder))
    p = min(p, max(0.0, winner_balance - limits.minimum))
    if limits.maximum is not None:
        p = min(p, max(0.0, limits.maximum - yielder_balance))
    return p


def society_share(delta_yielder: int, n_agents: int) -> float:
    """Pay-to-society: what each of the other n − 1 agents owes the yielder."""
    if n_agents <= 1:
        return 0.0
    return max(0, delta_yielder) / (n_agents - 1)


def society_debit(balance: float, share: float, limits: Limits) -> float:
    """What one agent actually pays of a society share, given its floor."""
    return min(share, max(0.0, balance - limits.minimum))


def society_credit(balance: float, delta_yielder: int, limits: Limits) -> float:
    """What the yielder receives under pay-to-society, given its ceiling."""
    p = float(max(0, delta_yielder))
    if limits.maximum is not None:
        p = min(p, max(0.0, limits.maximum - balance))
    return p


# ---------------------------------------------------------------------- payment rules
PaymentRule = Callable[[Deal, Limits], tuple[Transfer, ...]]


def peer(deal: Deal, limits: Limits) -> tuple[Transfer, ...]:
    """Eq. 6: the winner pays the yielder its Δ, capped by the winner's balance."""
    if deal.other_yields:
        amount = peer_payment(deal.balance_i, deal.balance_j, deal.delta_j, limits)
    else:
        amount = peer_payment(deal.balance_j, deal.balance_i, deal.delta_i, limits)
    return (Payment(deal.winner, deal.yielder, amount),)


def society(deal: Deal, limits: Limits) -> tuple[Transfer, ...]:
    """Pay to society: the winner pays nothing; everyone else shares the yielder's Δ."""
    return (Levy(deal.yielder, deal.delta_j if deal.other_yields else deal.delta_i),)


def none(deal: Deal, limits: Limits) -> tuple[Transfer, ...]:
    """No payment: balances move only by delay credits (urgency: who has waited most wins)."""
    return ()


PAYMENTS: dict[str, PaymentRule] = {"peer": peer, "society": society, "none": none}

if tuple(PAYMENTS) != get_args(PaymentName):
    raise RuntimeError("PaymentName and PAYMENTS must name the same rules in the same order")


def delay_credit(balance: float, delay: int, rate: float, limits: Limits) -> float:
    """The balance after a delivered task's delay credit: ``rate`` per tick of its delay, as far
    as the ceiling allows (a task delivered early earns nothing)."""
    gain = rate * max(0, delay)
    if limits.maximum is not None:
        gain = min(gain, max(0.0, limits.maximum - balance))
    return balance + gain


#: The Karma mechanisms beyond the paper's, as settings of a Karma policy (``karma``): each is
#: what docs/fairness.md describes, run by the fairness analysis, the safety sweep
#: and the process-equality tests. τ of delay_credit is the one tuned on seeds 41-80
#: (analyses/fairness.toml); delay_credit_peer was tried at τ 0.1 only.
MECHANISMS: dict[str, dict[str, object]] = {
    # Karma is earned only by suffering delay, 1 per tick of a delivered task's delay; no payments
    "delay_credit": {"payment": "none", "delay_credit": 1.0, "tau": 0.15},
    # the same credit on top of Eq. 6's payments
    "delay_credit_peer": {"payment": "peer", "delay_credit": 1.0, "tau": 0.1},
}


def settle(rule: str, deal: Deal, limits: Limits) -> tuple[Transfer, ...]:
    """The transfers a decided negotiation makes under a payment rule."""
    return PAYMENTS[rule](deal, limits)


def apply(agent: int, balance: float, transfers, limits: Limits, n_agents: int) -> float:
    """The balance of ``agent`` after a negotiation's transfers (the one place balances change)."""
    for t in transfers:
        balance = t.change(agent, balance, limits, n_agents)
    return balance


def paid_to_other(transfers, planner: int, other: int) -> float:
    """What the planner paid the other agent (negative: what it received from it), for the record."""
    for t in transfers:
        if isinstance(t, Payment):
            return t.amount if t.payer == planner else -t.amount
    return 0.0
