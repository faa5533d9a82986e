"""Karma ledgers: conservation where MODEL.md says it holds, limits always respected."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.karma import PAYMENTS, Deal, Levy, Limits, apply, settle, society_share
from karma_dmapf.sim.run import simulate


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


# ---------------------------------------------------------------------- the ledger, as properties
balances = st.integers(0, 60).map(float)
deltas = st.integers(-5, 30)


@settings(max_examples=300, deadline=None)
@given(yields=st.booleans(), di=deltas, dj=deltas, bi=balances, bj=balances, lo=st.integers(0, 10),
       hi=st.one_of(st.none(), st.integers(40, 80)))
def test_a_peer_payment_is_received_exactly_as_paid_and_keeps_both_within_limits(yields, di, dj, bi, bj, lo, hi):
    limits = Limits(lo, hi)
    bi, bj = max(bi, lo), max(bj, lo)
    if hi is not None:
        bi, bj = min(bi, hi), min(bj, hi)
    deal = Deal(1, 2, yields, di, dj, bi, bj)
    transfers = settle("peer", deal, limits)
    after_i, after_j = apply(1, bi, transfers, limits, 5), apply(2, bj, transfers, limits, 5)
    assert bi - after_i == after_j - bj  # what one pays, the other receives
    paid = bi - after_i if yields else bj - after_j  # only the winner pays, never more than the yielder's Δ
    assert 0 <= paid <= max(0, dj if yields else di)
    for b in (after_i, after_j):
        assert b >= lo and (hi is None or b <= hi)
    assert apply(3, 7.0, transfers, limits, 5) == 7.0  # nobody else is touched


@settings(max_examples=300, deadline=None)
@given(n=st.integers(2, 12), delta=st.integers(0, 30), yielder=st.integers(1, 12), yields=st.booleans(),
       rich=st.floats(30, 100))
def test_a_levy_is_shared_by_all_others_and_conserves_while_no_limit_binds(n, delta, yielder, yields, rich):
    yielder = 1 + (yielder - 1) % n
    other = 1 + yielder % n
    deal = Deal(yielder if yields is False else other, yielder if yields else other, True, delta, delta, rich, rich)
    (levy,) = settle("society", deal, Limits())
    assert levy == Levy(deal.yielder, delta)
    assert sum(society_share(delta, n) for _ in range(n - 1)) == pytest.approx(delta)  # the shares sum to Δ
    before = {a: rich for a in range(1, n + 1)}
    after = {a: apply(a, b, (levy,), Limits(), n) for a, b in before.items()}
    assert sum(after.values()) == pytest.approx(sum(before.values()), abs=1e-9)
    assert after[deal.yielder] == rich + delta


def test_a_levy_never_takes_a_payer_below_its_floor():
    (levy,) = settle("society", Deal(1, 2, True, 3, 9, 20.0, 20.0), Limits())
    assert apply(3, 0.5, (levy,), Limits(), 4) == 0.0 and apply(3, 10.0, (levy,), Limits(), 4) == 7.0


def test_the_payment_rules_are_a_registry():
    assert set(PAYMENTS) == {"peer", "society", "none"}
    with pytest.raises(ValueError, match="unknown payment rule 'bank'"):
        SimConfig(payment="bank")


def test_the_record_shows_what_the_planner_paid_and_what_it_received():
    from karma_dmapf.engine.karma import Payment, paid_to_other

    assert paid_to_other((Payment(1, 2, 3.0),), planner=1, other=2) == 3.0
    assert paid_to_other((Payment(2, 1, 3.0),), planner=1, other=2) == -3.0
    assert paid_to_other((), planner=1, other=2) == 0.0
