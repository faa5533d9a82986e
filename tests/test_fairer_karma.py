"""A fairer Karma: Karma earned by the delay a robot suffered (the delay credit), with or without
payments between the parties, in the simulator, in the ledger and over processes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from karma_dmapf.engine import karma
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.karma import MECHANISMS
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import World, problem
from karma_dmapf.sim.run import simulate


def test_a_delay_credit_is_the_rate_times_the_delay_within_the_ceiling():
    free = karma.Limits()
    assert karma.delay_credit(20.0, 7, 1.0, free) == 27.0
    assert karma.delay_credit(20.0, 7, 0.5, free) == 23.5
    assert karma.delay_credit(20.0, -3, 1.0, free) == 20.0  # an early delivery earns nothing
    assert karma.delay_credit(38.0, 7, 1.0, karma.Limits(0, 40)) == 40.0
    deal = karma.Deal(1, 2, True, 3, 4, 20.0, 20.0)
    assert karma.settle("none", deal, free) == ()


@pytest.mark.parametrize("grid,agents", [(5, 10), (10, 30)])
def test_without_payments_a_balance_is_its_robots_delay_to_date(grid, agents):
    cfg = SimConfig(policy="karma", grid=grid, agents=agents, ticks=200, loop="delay", seed=44, payment="none",
                    delay_credit=0.5, tau=0.1)
    r = simulate(cfg)
    assert r.violations == []
    for aid, balance in enumerate(r.karma_balances, start=1):
        earned = sum(max(0, t.delay()) for t in r.completed.get(aid, []))
        assert balance == cfg.initial_karma + 0.5 * earned
    assert len(set(r.karma_balances)) > 1  # the credits differ: they decide negotiations


def test_the_credit_changes_decisions_and_narrows_the_spread():
    common = dict(grid=5, agents=10, ticks=300, loop="delay", seed=41)
    util = simulate(SimConfig(policy="utilitarian", **common))
    fair = simulate(SimConfig(policy="karma", payment="none", delay_credit=1.0, tau=0.1, **common))
    key = "Std Cumulative Delay (per agent)"
    assert fair.metrics[key] < util.metrics[key]
    # a payment rule with credits on top: payments and credits both move balances
    both = simulate(SimConfig(policy="karma", payment="peer", delay_credit=1.0, tau=0.1, **common))
    assert both.karma_balances != fair.karma_balances and both.violations == []


def test_the_paper_policies_ignore_the_credit_and_digests_stay():
    assert "delay_credit" not in SimConfig().to_dict()
    a = simulate(SimConfig(policy="utilitarian", grid=5, agents=8, ticks=60, seed=3))
    b = simulate(SimConfig(policy="utilitarian", grid=5, agents=8, ticks=60, seed=3, delay_credit=2.0))
    assert a.metrics == b.metrics


def test_bad_credits_are_refused():
    with pytest.raises(ValueError, match="delay_credit"):
        SimConfig(delay_credit=-1)
    bad = subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", "--delay-credit", "nan"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    world = World.of(SimConfig(grid=5, agents=4, ticks=100))
    ok = m.Release(tick=3, sender=0, agent=2, task=5, delay=12)
    assert problem(ok, world, 2) is None
    assert problem(m.Release(tick=3, sender=0, agent=2, task=5, delay=-1), world, 2) == ("field", "delay -1")
    assert problem(m.Release(tick=3, sender=0, agent=2, task=5, delay=10**9), world, 2) is not None


def test_every_mechanism_is_named_in_the_registry():
    assert set(MECHANISMS) == {"delay_credit", "delay_credit_peer"}
    for settings in MECHANISMS.values():
        assert settings["payment"] in karma.PAYMENTS and SimConfig(policy="karma", **settings)


@pytest.mark.processes
@pytest.mark.parametrize("name,order", [("delay_credit", "v2"), ("delay_credit_peer", "v1")])
def test_every_mechanism_over_zenoh_equals_the_simulator(name, order, tmp_path):
    # the ledger books each credit in the order of the tick's negotiations (v1 closes deliveries
    # after planning, v2 before): any slip is a balance fault and a departure from the simulator
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=42, loop="delay", step_order=order,
                    **MECHANISMS[name])
    run, records = processes(cfg, tmp_path, world=f"credit-{name}")
    assert_same(run, records, cfg)
    assert len(set(run["karma_balances"])) > 1


def test_a_watchdog_that_forgets_gone_agents_keeps_the_credits_of_live_ones():
    # the coordinator's watchdog (routes overdue) drops what stopped agents said this tick from
    # the ledger's log; delay credits are the coordinator's own entries and stay for live robots
    from karma_dmapf.coordinator.audit import Credit
    from karma_dmapf.coordinator.brain import CoordinatorBrain

    c = CoordinatorBrain(SimConfig(policy="karma", grid=5, agents=4, payment="none", delay_credit=1.0), audit=True)
    c.auditor.credit(2, 5)
    c.auditor.credit(4, 3)
    c.auditor.log.append(m.Levy(tick=1, sender=4, round=1, yielder=4, delta=2))
    c.state.live = {1, 2, 3}
    c.routes_overdue()
    assert c.auditor.log == [Credit(2, 5)]
