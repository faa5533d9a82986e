"""The negotiation policies, one registry: each policy's decision rule and what it switches on
(MODEL.md §9–§11, §13).

A rule is a pure function of the two sides' numbers, the run's parameters and a coin; both
sides of a negotiation can evaluate it and agree without a third party.

Adding a policy is an edit to this file (plus its tests): write its rule, add its name to
:data:`PolicyName` and one :class:`Policy` entry to :data:`POLICIES`. Everything else — the
configuration, the command lines, scenario and experiment files, the agents, the reports —
reads the registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple, get_args

from karma_dmapf.engine.types import INF

PolicyName = Literal["token_passing", "egoistic", "utilitarian", "karma", "trip_karma"]


class Sides(NamedTuple):
    """What a rule sees: the planner i and the agent j it conflicts with."""

    delta_i: int  # i's cost to change (INF: i cannot avoid j)
    delta_j: int  # j's cost to change (its alternative exists)
    j_idle: bool
    balance_i: float
    balance_j: float


class Verdict(NamedTuple):
    """A rule's decision: whether j yields, and the tie coin's value when it was tossed."""

    other_yields: bool
    coin: bool | None = None


@dataclass(frozen=True, slots=True)
class Terms:
    """The run's parameters a rule may read."""

    tau: float = 0.0  # Karma influence τ
    threshold: float = 0.0  # Karma decision threshold δ


Coin = Callable[[], bool]
Rule = Callable[[Sides, Terms, Coin], Verdict]


# ---------------------------------------------------------------------- the rules
def egoistic(s: Sides, terms: Terms, coin: Coin) -> Verdict:
    """Eq. 2: j yields only when avoiding costs it nothing; an idle j never yields."""
    dj = INF if s.j_idle else s.delta_j
    return Verdict(dj <= 0)


def utilitarian(s: Sides, terms: Terms, coin: Coin) -> Verdict:
    """Eq. 3: whoever loses less gives way; an infeasible planner always wins; ties by coin."""
    dj = INF if s.j_idle else s.delta_j
    di = s.delta_i
    if di == INF or di > dj:
        return Verdict(True)
    if di < dj:
        return Verdict(False)
    c = coin()
    return Verdict(c, c)


def karma(s: Sides, terms: Terms, coin: Coin) -> Verdict:
    """Eq. 5: costs adjusted by τ·balance; infeasible planner wins, idle j never yields."""
    if s.delta_i == INF:
        return Verdict(True)
    if s.j_idle:
        return Verdict(False)
    # float64, product first, exactly as the reference evaluates it
    adj_i = s.delta_i + terms.tau * s.balance_i
    adj_j = s.delta_j + terms.tau * s.balance_j
    diff = adj_i - adj_j
    if diff > terms.threshold:
        return Verdict(True)
    if diff < terms.threshold:
        return Verdict(False)
    c = coin()
    return Verdict(c, c)


# ---------------------------------------------------------------------- the registry
@dataclass(frozen=True, slots=True)
class Policy:
    """One policy: its rule and the switches the engine reads."""

    name: str
    label: str  # for tables and figures
    rule: Rule | None  # None: planners never negotiate (token passing, in id order)
    reference_name: str  # the reference code's controller name (its result files)
    paper_name: str | None  # the controller whose logs the paper's figures show for it (None: none)
    uses_karma: bool = False  # balances move, by the run's payment rule
    resets_on_pickup: bool = False  # the balance returns to the initial value at every pickup
    summary: str = ""

    @property
    def negotiates(self) -> bool:
        """Whether planners negotiate (and so are taken in a shuffled order)."""
        return self.rule is not None


POLICIES: dict[str, Policy] = {p.name: p for p in (
    Policy("token_passing", "Token passing", None, "DECENTRALIZED_TOKEN_PASSING", "DECENTRALIZED_TOKEN_PASSING",
           summary="plan around everyone's committed route, in id order; a busy robot without a route steps aside"),
    Policy("egoistic", "Egoistic", egoistic, "DECENTRALIZED_NEGOTIATE_EGOISTIC",
           "DECENTRALIZED_NEGOTIATE_EGOISTIC",
           summary="the other gives way only if that costs it nothing (Eq. 2)"),
    Policy("utilitarian", "Utilitarian", utilitarian, "DECENTRALIZED_NEGOTIATE_UTILITARIAN",
           "DECENTRALIZED_NEGOTIATE_ALTRUISTIC",
           summary="whoever loses less gives way, a coin on ties (Eq. 3; the paper's 'altruistic')"),
    Policy("karma", "Karma", karma, "DECENTRALIZED_NEGOTIATE_KARMA", "DECENTRALIZED_NEGOTIATE_TRIP_KARMA",
           uses_karma=True,
           summary="costs adjusted by τ × balance, the winner pays the yielder (Eq. 5, 6); no reset"),
    Policy("trip_karma", "Trip Karma", karma, "DECENTRALIZED_NEGOTIATE_TRIP_KARMA",
           "DECENTRALIZED_NEGOTIATE_TRIP_KARMA", uses_karma=True, resets_on_pickup=True,
           summary="Karma with the balance reset at every pickup (the paper's original Karma)"),
)}

if tuple(POLICIES) != get_args(PolicyName):  # one list of names, checked where it is written
    raise RuntimeError("PolicyName and POLICIES must name the same policies in the same order")


def policy(name: str) -> Policy:
    """The registered policy of a name (ValueError naming the choices)."""
    try:
        return POLICIES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown policy {name!r} (choose {', '.join(POLICIES)})") from None


def decide(rule: Rule, sides: Sides, terms: Terms, coin: Coin) -> Verdict:
    """A rule's verdict (kept as one entry point so that every caller decides alike)."""
    return rule(sides, terms, coin)
