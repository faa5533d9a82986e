"""The embedding API (sim/fleet.py) driven by a host: our own loop, and POGEMA's lifelong
environment on the Kiva map with its own goals and its own throughput metric."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from karma_dmapf.engine.types import Action
from karma_dmapf.sim.fleet import Fleet

STARTS = [(1, 31), (2, 31), (4, 31), (5, 31)]


def host_loop(fleet: Fleet, steps: int, seed: int) -> tuple[int, list]:
    """A minimal host: random goals on free cells, every action applied, a new goal on arrival."""
    rng = np.random.default_rng(seed)
    free = fleet.grid.spawn_cells
    n = len(STARTS)
    goals = [fleet.grid.xy(free[int(rng.integers(len(free)))]) for _ in range(n)]
    positions = [p[:2] for p in fleet.positions]
    reached, trace = 0, []
    for _ in range(steps):
        actions = fleet.step(goals, positions=positions)
        trace.append(actions)
        moves = [fleet.move(k, a) for k, a in enumerate(actions)]
        positions = [(x + dx, y + dy) for (x, y), (dx, dy) in zip(positions, moves)]
        assert len(set(positions)) == n  # never two robots on one cell
        for k in range(n):
            if positions[k] == goals[k]:
                reached += 1
                goals[k] = fleet.grid.xy(free[int(rng.integers(len(free)))])
    return reached, trace


def test_a_host_drives_the_fleet_step_by_step():
    fleet = Fleet("kiva", starts=STARTS, policy="karma", seed=3)
    reached, trace = host_loop(fleet, 120, seed=3)
    assert reached > 0 and fleet.steps == 120
    assert reached - len(STARTS) <= fleet.goals_reached <= reached  # a goal is booked the step after
    assert all(a in tuple(Action) for step in trace for a in step)
    again = Fleet("kiva", starts=STARTS, policy="karma", seed=3)
    assert host_loop(again, 120, seed=3)[1] == trace  # the same seed, the same actions


def test_the_fleet_refuses_what_it_cannot_plan_for():
    fleet = Fleet("kiva", starts=STARTS, policy="egoistic")
    with pytest.raises(ValueError, match="4 robots"):
        fleet.step([(1, 31)])
    with pytest.raises(ValueError, match="not a free cell"):
        fleet.step([(8, 30)] * 4)  # a shelf of the Kiva map
    fleet.step([(10, 0)] * 4)
    with pytest.raises(ValueError, match="every action must be applied"):
        fleet.step([(10, 0)] * 4, positions=[(0, 0)] * 4)
    with pytest.raises(ValueError):
        Fleet("kiva", starts=[(8, 30)])  # a robot on a shelf


def test_pogema_lifelong_on_the_kiva_map_with_our_planner():
    pytest.importorskip("pogema")
    from karma_dmapf.sim.pogema_host import run_in_pogema

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_in_pogema("kiva", agents=32, steps=64, policy="karma", seed=1, make_way=True)
    # POGEMA's own metric counts the goals our planner's actions reached in its world
    assert r["steps"] == 64 and r["goals"] > 0
    assert r["pogema_throughput"] == pytest.approx(r["goals"] / 64)
    assert r["goals"] - 32 <= r["fleet_goals"] <= r["goals"]
