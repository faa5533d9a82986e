"""Decision tables of every rule, Karma payments and the case counter key."""

from __future__ import annotations

import pytest

from karma_dmapf.engine.karma import Limits, peer_payment, society_credit, society_debit, society_share
from karma_dmapf.engine.policies import Sides, Terms, egoistic, karma, utilitarian
from karma_dmapf.engine.results import case_key
from karma_dmapf.engine.types import INF


def never():
    raise AssertionError("the coin must not be tossed here")


def heads():
    return True


def tails():
    return False


def S(di, dj, idle=False, ki=20, kj=20):
    return Sides(di, dj, idle, ki, kj)


@pytest.mark.parametrize("sides, expected", [
    (S(5, 0), True),        # avoiding is free for j: it yields
    (S(5, -2), True),       # it even gains
    (S(5, 1), False),       # any cost and j keeps its route
    (S(INF, 3), False),     # egoistic ignores that i cannot avoid j
    (S(1, 0, idle=True), False),  # an idle j never yields
])
def test_egoistic(sides, expected):
    assert egoistic(sides, Terms(), never).other_yields is expected


@pytest.mark.parametrize("sides, coin, expected, tossed", [
    (S(INF, 3), never, True, None),             # infeasible planner always wins
    (S(INF, 0, idle=True), never, True, None),  # ... and sends an idle j to park
    (S(4, 2), never, True, None),               # i would lose more: j yields
    (S(2, 4), never, False, None),              # j would lose more: i yields
    (S(3, 5, idle=True), never, False, None),   # idle j counts as infeasible
    (S(3, 3), heads, True, True),               # tie: the coin decides
    (S(3, 3), tails, False, False),
])
def test_utilitarian(sides, coin, expected, tossed):
    out = utilitarian(sides, Terms(), coin)
    assert out.other_yields is expected and out.coin is tossed


@pytest.mark.parametrize("sides, tau, coin, expected", [
    (S(INF, 3), 0.15, never, True),
    (S(2, 9, idle=True), 0.15, never, False),          # idle j: i yields
    (S(INF, 9, idle=True), 0.15, never, True),         # unless i cannot avoid it
    (S(3, 1, ki=0, kj=10), 0.15, never, True),         # 3 > 1 + 1.5
    (S(3, 1, ki=0, kj=20), 0.15, never, False),        # 3 < 1 + 3: the richer j wins
    (S(1, 3, ki=40, kj=0), 0.15, never, True),         # 1 + 6 > 3: the rich i wins
    (S(3, 3, ki=10, kj=10), 0.15, heads, True),        # equal adjusted costs: coin
    (S(3, 3, ki=10, kj=10), 0.15, tails, False),
    (S(2, 4, ki=20, kj=20), 0.0, never, False),        # τ = 0 is utilitarian
])
def test_karma(sides, tau, coin, expected):
    assert karma(sides, Terms(tau), coin).other_yields is expected


@pytest.mark.parametrize("di, dj, delta, coin, expected", [
    (5, 3, 1.0, never, True),     # 5 − 3 = 2 > δ = 1: j yields
    (4, 3, 2.0, never, False),    # 1 < δ = 2: i yields although its cost is higher
    (5, 3, 2.0, heads, True),     # 2 = δ: the coin
    (5, 3, 2.0, tails, False),
    (3, 4, -2.0, never, True),    # −1 > δ = −2: j yields although its cost is higher
    (3, 6, -2.0, never, False),   # −3 < −2
    (3, 5, -2.0, tails, False),   # −2 = δ: the coin
])
def test_karma_compares_the_adjusted_difference_with_the_threshold(di, dj, delta, coin, expected):
    out = karma(S(di, dj), Terms(0.15, delta), coin)
    assert out.other_yields is expected and (out.coin is None) == (coin is never)


def test_karma_with_tau_zero_is_utilitarian_everywhere():
    for di in (-2, 0, 1, 5, INF):
        for dj in (-1, 0, 2, 5):
            for idle in (False,):
                a = karma(S(di, dj, idle), Terms(), heads).other_yields
                b = utilitarian(S(di, dj, idle), Terms(), heads).other_yields
                assert a == b


def test_peer_payment_is_the_yielders_delta_within_the_winners_balance():
    free = Limits()
    assert peer_payment(20, 5, 3, free) == 3
    assert peer_payment(2, 5, 3, free) == 2       # capped at the payer's balance
    assert peer_payment(20, 5, -4, free) == 0     # never negative
    assert peer_payment(20, 5, 3, Limits(0, 6)) == 1  # the yielder's ceiling
    assert peer_payment(20, 5, 30, Limits(15, None)) == 5  # the payer's floor


def test_society_shares_and_limits():
    assert society_share(9, 4) == 3.0
    assert society_share(-2, 4) == 0.0
    assert society_share(5, 1) == 0.0
    assert society_debit(1.0, 3.0, Limits()) == 1.0
    assert society_credit(10, 4, Limits(0, 12)) == 2.0


def test_case_key_text():
    assert case_key(False, 3, True, True) == "busy other, self feasible, other feasible, other yields"
    assert case_key(True, INF, False, False) == "idle other, self infeasible, other infeasible, self yields"


def test_utilitarian_never_sends_an_idle_agent_away_for_a_planner_that_can_go_round():
    from karma_dmapf.engine.policies import Sides, Terms, utilitarian

    def verdict(di, dj, idle):
        return utilitarian(Sides(di, dj, idle, 0.0, 0.0), Terms(), lambda: True).other_yields

    assert verdict(3, 0, idle=True) is False  # idle j's Δ counts as infeasible: the planner goes round
    assert verdict(3, 0, idle=False) is True  # a busy j that loses nothing gives way
    assert verdict(INF, 5, idle=True) is True  # a planner that cannot avoid j always wins
