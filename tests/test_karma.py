"""Karma ledgers: conservation where MODEL.md says it holds, limits always respected."""

from __future__ import annotations

import pytest

from engine.config import SimConfig
from sim.run import simulate


def paid(result) -> float:
    return sum(abs(n.payment) for rec in result.records for n in rec.negotiations)


@pytest.mark.parametrize("seed", [41, 42, 43])
def test_pay_to_peer_without_reset_conserves_the_total(seed):
    r = simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=seed))
    assert paid(r) > 0
    assert sum(r.karma_balances) == 20 * 10
    assert min(r.karma_balances) >= 0


def test_trip_karma_resets_so_the_total_moves():
    r = simulate(SimConfig(policy="trip_karma", grid=5, agents=10, ticks=100, seed=41))
    assert paid(r) > 0 and sum(r.karma_balances) != 20 * 10


def test_balance_limits_are_respected():
    r = simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=150, seed=5, min_balance=5,
                           max_balance=30, initial_karma=20))
    assert paid(r) > 0
    assert sum(r.karma_balances) == 200
    for rec in r.records:
        for a in rec.agents:
            assert 5 <= a.balance <= 30


def test_pay_to_society_conserves_without_a_floor():
    r = simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=42, payment="society",
                           min_balance=-1e9))
    assert paid(r) == 0  # nothing moves bilaterally under pay-to-society
    assert sum(r.karma_balances) == pytest.approx(200, abs=1e-6)
    assert max(r.karma_balances) > 20


def test_no_karma_moves_under_the_other_policies():
    for policy in ("token_passing", "egoistic", "utilitarian"):
        r = simulate(SimConfig(policy=policy, grid=5, agents=10, ticks=60, seed=41))
        assert r.karma_balances == [20] * 10
