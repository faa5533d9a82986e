"""Named micro-scenarios with exact outcomes."""

from __future__ import annotations

import pytest
from helpers import exhaustive_length

from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.reservations import Trajectory, TrajectoryView
from karma_dmapf.engine.types import Action
from karma_dmapf.sim.run import simulate

F, L, R, W = Action.FORWARD, Action.LEFT, Action.RIGHT, Action.WAIT


def events(result, kinds=("picked", "delivered")):
    return [(rec.tick, e.kind, e.agent) for rec in result.records for e in rec.tasks if e.kind in kinds]


def run(policy, layout, ticks=30, grid=3):
    cfg = SimConfig(policy=policy, grid=grid, agents=len(layout.agents), ticks=ticks, seed=1)
    result = simulate(cfg, layout=layout)
    assert result.violations == []
    return result


def test_head_on_in_a_row_the_planner_steps_out_of_the_way():
    # B drives west along y = 1 from (3,1) to (1,1), where A stands facing east and wants (3,1).
    # A cannot stay (B arrives at t = 2) and cannot pass B in the row: it leaves sideways and
    # comes round, 7 actions instead of 2.
    grid = Grid(5)
    view = TrajectoryView(grid, 20)
    view.update(Trajectory.build(grid, 2, 1, 0, grid.cell(3, 1), 3, [F, F]))
    view.update(Trajectory.build(grid, 1, 1, 0, grid.cell(1, 1), 1, []))
    planner = Planner(grid, 20, 100_000, exact=False)
    route = planner.token_passing(view, 1, grid.cell(3, 1), step_aside=False)
    assert len(route) == 7
    table = view.table_excluding((1,))
    assert exhaustive_length(grid, grid.cell(1, 1), 1, grid.cell(3, 1), table, 20) == 7
    cells = Trajectory.build(grid, 1, 2, 0, grid.cell(1, 1), 1, route).cells
    assert view.conflicting_agents(1, cells) == []


RESTING = Layout(agents=((1, 1, 1), (3, 3, 0)), tasks=(((2, 1), (3, 3)),))


@pytest.mark.parametrize("policy", ["utilitarian", "karma"])
def test_goal_held_by_a_resting_agent_it_is_sent_to_park(policy):
    # A picks up at t = 2; its delivery (3,3) holds idle B. A cannot avoid B (Δ_i infeasible),
    # so B parks at (2,3) (turn left, forward: Δ_j = 2) and A arrives 4 actions later.
    result = run(policy, RESTING)
    assert events(result) == [(2, "picked", 1), (6, "delivered", 1)]
    (neg,) = [n for rec in result.records for n in rec.negotiations]
    assert (neg.planner, neg.other, neg.delta_i, neg.delta_j, neg.idle, neg.other_yields) == (1, 2, None, 2, True, True)
    assert neg.payment == 0  # no Karma changes hands with an idle agent


def test_goal_held_by_a_resting_agent_gridlocks_egoistic_and_token_passing():
    # The idle blocker never gives way under egoistic (open bug #9) and nobody asks it under
    # token passing: the task is picked up but never delivered.
    for policy in ("egoistic", "token_passing"):
        assert events(run(policy, RESTING)) == [(2, "picked", 1)]


SWAP = Layout(agents=((1, 2, 1), (3, 2, 3)), tasks=(((1, 2), (3, 2)), ((3, 2), (1, 2))))


@pytest.mark.parametrize("policy, expected", [
    ("token_passing", [(1, "picked", 1), (1, "picked", 2), (4, "delivered", 2), (12, "delivered", 1)]),
    ("egoistic", [(1, "picked", 1), (1, "picked", 2), (4, "delivered", 2), (12, "delivered", 1)]),
    ("utilitarian", [(1, "picked", 1), (1, "picked", 2), (3, "delivered", 1), (8, "delivered", 2)]),
    ("karma", [(1, "picked", 1), (1, "picked", 2), (3, "delivered", 1), (8, "delivered", 2)]),
])
def test_two_agents_standing_on_each_others_targets(policy, expected):
    # Both pick up where they stand and must deliver to the other's cell. Without fix #1 this
    # was a permanent deadlock; now one of them gives way (utilitarian: the planner cannot
    # avoid the other, so the other yields; token passing: the step-aside of fix #10).
    assert events(run(policy, SWAP)) == expected


CYCLE = Layout(agents=((1, 1, 1), (3, 1, 0), (2, 3, 3)),
               tasks=(((1, 1), (3, 1)), ((3, 1), (2, 3)), ((2, 3), (1, 1))))


@pytest.mark.parametrize("policy", ["token_passing", "egoistic", "utilitarian", "karma"])
def test_three_agents_in_a_cycle_all_deliver(policy):
    result = run(policy, CYCLE)
    delivered = sorted(a for _, kind, a in events(result) if kind == "delivered")
    assert delivered == [1, 2, 3]
    assert result.starving == []


TWO_TRIPS = Layout(agents=((1, 1, 1),), tasks=(((2, 1), (3, 3)), ((1, 3), (3, 1))))


@pytest.mark.parametrize("order, picked, delivered, reassigned", [("v2", 2, 6, 6), ("v1", 3, 7, 8)])
def test_the_v1_step_order_plans_a_step_late_and_releases_after_assigning(order, picked, delivered, reassigned):
    # v2: close, top up, assign, plan: a task assigned at t is planned at t and picked up at
    # t + 1; the delivering agent gets its next task in the same step. v1 (the paper's code):
    # plan, top up, assign, close: the newly assigned agent plans only at the next step, and the
    # one delivering is released after that step's assignment, so it waits a step for its next.
    cfg = SimConfig(policy="karma", grid=3, agents=1, ticks=20, seed=1, step_order=order)
    result = simulate(cfg, layout=TWO_TRIPS)
    assert result.violations == []
    got = [(rec.tick, e.kind, e.task) for rec in result.records for e in rec.tasks
           if e.kind in ("assigned", "picked", "delivered")][:4]
    assert got == [(1, "assigned", 1), (picked, "picked", 1), (delivered, "delivered", 1),
                   (reassigned, "assigned", 2)]
