"""Bilateral negotiation rules and Karma payments (MODEL.md §10–§11, §13).

A rule is a pure function of the two sides' numbers and a coin; both sides of a negotiation
can evaluate it and agree without a third party. Payments are a separate registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from engine.types import INF

Policy = Literal["token_passing", "egoistic", "utilitarian", "karma", "trip_karma"]
POLICIES: tuple[str, ...] = ("token_passing", "egoistic", "utilitarian", "karma", "trip_karma")
#: The reference code's controller names, for reading and writing its result files.
REFERENCE_NAMES = {
    "token_passing": "DECENTRALIZED_TOKEN_PASSING",
    "egoistic": "DECENTRALIZED_NEGOTIATE_EGOISTIC",
    "utilitarian": "DECENTRALIZED_NEGOTIATE_UTILITARIAN",
    "karma": "DECENTRALIZED_NEGOTIATE_KARMA",
    "trip_karma": "DECENTRALIZED_NEGOTIATE_TRIP_KARMA",
}


@dataclass(frozen=True, slots=True)
class Sides:
    """What a rule sees: the planner i and the agent j it conflicts with."""

    delta_i: int  # i's cost to change (INF: i cannot avoid j)
    delta_j: int  # j's cost to change (its alternative exists)
    j_idle: bool
    balance_i: float
    balance_j: float


@dataclass(frozen=True, slots=True)
class Outcome:
    """A rule's verdict: whether j yields, and whether the tie coin decided it."""

    other_yields: bool
    coin: bool | None = None  # the coin's value when it was tossed


Coin = Callable[[], bool]


def egoistic(s: Sides, tau: float, threshold: float, coin: Coin) -> Outcome:
    """Eq. 2: j yields only when avoiding costs it nothing; an idle j never yields."""
    dj = INF if s.j_idle else s.delta_j
    return Outcome(dj <= 0)


def utilitarian(s: Sides, tau: float, threshold: float, coin: Coin) -> Outcome:
    """Eq. 3: whoever loses less gives way; an infeasible planner always wins; ties by coin."""
    dj = INF if s.j_idle else s.delta_j
    di = s.delta_i
    if di == INF:
        return Outcome(True)
    if di > dj:
        return Outcome(True)
    if di < dj:
        return Outcome(False)
    c = coin()
    return Outcome(c, c)


def karma(s: Sides, tau: float, threshold: float, coin: Coin) -> Outcome:
    """Eq. 5: costs adjusted by τ·balance; infeasible planner wins, idle j never yields."""
    if s.delta_i == INF:
        return Outcome(True)
    if s.j_idle:
        return Outcome(False)
    # float64, product first, exactly as the reference evaluates it
    adj_i = s.delta_i + tau * s.balance_i
    adj_j = s.delta_j + tau * s.balance_j
    diff = adj_i - adj_j
    if diff > threshold:
        return Outcome(True)
    if diff < threshold:
        return Outcome(False)
    c = coin()
    return Outcome(c, c)


RULES: dict[str, Callable[[Sides, float, float, Coin], Outcome]] = {
    "egoistic": egoistic,
    "utilitarian": utilitarian,
    "karma": karma,
    "trip_karma": karma,
}

PaymentRule = Literal["peer", "society"]
PAYMENT_RULES: tuple[str, ...] = ("peer", "society")


@dataclass(frozen=True, slots=True)
class Limits:
    """Optional bounds on a balance (None: unbounded above; the floor defaults to 0)."""

    minimum: float = 0
    maximum: float | None = None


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


def case_key(j_idle: bool, delta_i: int, j_has_alternative: bool, other_yields: bool) -> str:
    """The reference's negotiation-case counter key (MODEL.md §10)."""
    return (
        f"{'idle' if j_idle else 'busy'} other, "
        f"self {'infeasible' if delta_i == INF else 'feasible'}, "
        f"other {'feasible' if j_has_alternative else 'infeasible'}, "
        f"{'other' if other_yields else 'self'} yields"
    )
