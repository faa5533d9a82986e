"""The safety checker, and zero violations and starving agents over many seeds and policies."""

from __future__ import annotations

import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.karma import MECHANISMS
from karma_dmapf.engine.safety import check_tick
from karma_dmapf.sim.batch import expand, run_many
from karma_dmapf.sim.run import simulate

POLICIES = ["token_passing", "egoistic", "utilitarian", "karma", "trip_karma"]


def test_checker_reports_each_kind_as_data():
    before = {1: (1, 1, 1), 2: (2, 1, 3), 3: (4, 4, 0), 4: (0, 0, 0)}
    after = {1: (2, 1, 1), 2: (1, 1, 3), 3: (4, 4, 2), 4: (0, -1, 0)}
    kinds = sorted(v.kind for v in check_tick(Grid(5), 1, before, after))
    assert kinds == ["illegal_move", "illegal_move", "out_of_grid", "swap"]
    assert check_tick(Grid(5), 1, {1: (1, 1, 0)}, {1: (1, 2, 0)}) == []
    (v,) = check_tick(Grid(5), 1, {1: (1, 1, 0), 2: (1, 3, 2)}, {1: (1, 2, 0), 2: (1, 2, 2)})
    assert v.kind == "vertex" and v.agents == (1, 2)


@pytest.mark.parametrize("pose", [(5, 2, 0), (2, 5, 1), (-1, 2, 2), (2, -1, 3), (2, 2, 4), (2, 2, -1)])
def test_a_pose_just_off_the_grid_is_out_of_it(pose):
    # the last row and column are on the grid, one further is not
    assert check_tick(Grid(5), 1, {}, {1: (4, 4, 0), 2: (0, 0, 3)}) == []
    (v,) = check_tick(Grid(5), 6, {}, {3: pose})
    assert (v.kind, v.tick, v.agents, v.cell) == ("out_of_grid", 6, (3,), pose[:2])


def test_running_into_a_stopped_robot_is_a_vertex_conflict():
    stopped = {(2, 2): 7}
    (v,) = check_tick(Grid(5), 3, {1: (2, 1, 0)}, {1: (2, 2, 0)}, stopped)
    assert (v.kind, v.agents, v.cell) == ("vertex", (7, 1), (2, 2))
    assert check_tick(Grid(5), 3, {1: (2, 1, 0)}, {1: (2, 1, 0)}, stopped) == []


def _unsafe(configs, jobs=None):
    results = run_many(configs, jobs=jobs, progress=False)
    return [(r.config.policy, r.config.seed, r.violations[:2], r.starving) for r in results
            if r.violations or r.starving]


@pytest.mark.parametrize("grid, agents", [(5, 10), (10, 30)])
def test_no_violation_and_no_starving_agent(grid, agents):
    assert _unsafe(expand(SimConfig(grid=grid, agents=agents, ticks=100), POLICIES, range(41, 44)), jobs=1) == []


@pytest.mark.parametrize("name", sorted(MECHANISMS))
def test_no_violation_and_no_starving_agent_under_the_karma_mechanisms(name):
    configs = [c for loop in ("benchmark", "delay") for g, n in ((5, 10), (10, 30))
               for c in expand(SimConfig(grid=g, agents=n, ticks=100, loop=loop, **MECHANISMS[name]), ["karma"],
                               range(41, 44))]
    assert _unsafe(configs, jobs=1) == []


@pytest.mark.heavy
@pytest.mark.parametrize("grid, agents, seeds", [(5, 10, range(41, 61)), (10, 30, range(41, 61))])
def test_no_violation_and_no_starving_agent_over_20_seeds(grid, agents, seeds):
    # for the benchmark run (benchmarks/safety_sweep.py, or pytest -m heavy)
    assert _unsafe(expand(SimConfig(grid=grid, agents=agents, ticks=100), POLICIES, seeds)) == []


@pytest.mark.heavy
def test_no_violation_and_no_starving_agent_on_the_largest_scenario():
    assert _unsafe(expand(SimConfig(grid=15, agents=80, ticks=100), POLICIES, range(41, 44))) == []


@pytest.mark.parametrize("policy", ["token_passing", "egoistic", "utilitarian", "karma", "trip_karma"])
def test_the_v1_step_order_is_safe_and_completes_fewer_tasks(policy):
    # the paper's original order: a newly assigned agent idles a step, a delivering one another
    v1 = [simulate(SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=s, step_order="v1"))
          for s in range(41, 46)]
    v2 = [simulate(SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=s)) for s in range(41, 46)]
    assert all(r.violations == [] and r.starving == [] for r in v1)
    done = [sum(r.metrics["Completed Tasks"] for r in runs) for runs in (v1, v2)]
    assert done[0] < 0.9 * done[1]
