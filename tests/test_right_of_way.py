"""The right of way (engine/traffic/right_of_way.py): who claims which cells, what a claim does to the
others' plans and the claimant's, and that it travels in the Tick (processes equal the simulator)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import Grid, grid_of
from karma_dmapf.engine.maps import resolve
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.reservations import Trajectory, TrajectoryView
from karma_dmapf.engine.traffic.right_of_way import REACH, claims
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.sim.run import simulate

EAST = 1  # DIRS[1] = (1, 0)


def test_a_robot_standing_stalled_claims_the_first_free_cells_of_its_way():
    grid = Grid(9)
    me, goal = grid.cell(1, 1), grid.cell(8, 1)
    poses = {1: (me, EAST), 2: (grid.cell(5, 5), 0)}
    got = claims(grid, poses, {1: goal}, {1: 0}, set(), tick=10, after=4)
    assert got == {1: tuple(grid.cell(x, 1) for x in range(2, 2 + REACH))}
    # not yet stalled long enough, not standing still, or the rule off: no claim
    assert claims(grid, poses, {1: goal}, {1: 7}, set(), tick=10, after=4) == {}
    assert claims(grid, poses, {1: goal}, {1: 0}, {1}, tick=10, after=4) == {}
    assert claims(grid, poses, {1: goal}, {1: 0}, set(), tick=10, after=0) == {}
    # up to the first cell another robot stands still on (a queue's head claims, the queue does not)
    poses[2] = (grid.cell(3, 1), EAST)
    assert claims(grid, poses, {1: goal, 2: goal}, {1: 0, 2: 0}, set(), tick=10, after=4) == {
        1: (grid.cell(2, 1),), 2: tuple(grid.cell(x, 1) for x in range(4, 4 + REACH))}
    # a robot that drives on leaves its cell: the claim takes it too
    assert claims(grid, poses, {1: goal, 2: goal}, {1: 0, 2: 0}, {2}, tick=10, after=4) == got


def test_the_longest_stalled_robot_claims_a_cell_first():
    grid = Grid(9)
    poses = {1: (grid.cell(1, 3), EAST), 2: (grid.cell(3, 1), 0)}  # both drive through (3, 3)
    goals = {1: grid.cell(8, 3), 2: grid.cell(3, 8)}
    first = claims(grid, poses, goals, {1: 2, 2: 1}, set(), tick=20, after=4)
    assert grid.cell(3, 3) in first[2] and grid.cell(3, 3) not in first.get(1, ())
    second = claims(grid, poses, goals, {1: 1, 2: 2}, set(), tick=20, after=4)
    assert grid.cell(3, 3) in second[1] and grid.cell(3, 3) not in second.get(2, ())


def test_nobody_but_the_claimant_plans_into_a_claimed_cell():
    grid = Grid(9)
    view = TrajectoryView(grid, 20)
    view.update(Trajectory.build(grid, 1, 1, 0, grid.cell(1, 4), EAST, ()))  # the claimant
    view.update(Trajectory.build(grid, 2, 1, 0, grid.cell(2, 2), 0, ()))  # drives north through (2, 4)
    planner = Planner(grid, 20, 10_000, exact=False)
    through = grid.cell(2, 4)

    def cells(route, aid):
        return grid.replay(*view.pose(aid), route)[0]

    straight = planner.around_everyone(view, 2, grid.cell(2, 8))
    assert through in cells(straight, 2)
    view.set_claims({1: (through,)})
    detour = planner.around_everyone(view, 2, grid.cell(2, 8))
    assert detour is not None and through not in cells(detour, 2) and len(detour) > len(straight)
    around = planner.plan_around(view, 2, grid.cell(2, 8), [])  # negotiation's plans too
    assert around is not None and through not in cells(around, 2)
    mine = planner.around_everyone(view, 1, grid.cell(4, 4))
    assert through in cells(mine, 1)
    assert view.conflicting_agents(2, cells(straight, 2)) == []  # a claim is no one to negotiate with
    view.update(Trajectory.build(grid, 1, 2, 0, grid.cell(1, 4), EAST, mine))
    assert view.claims == {}  # the claimant drove: its route holds what it needs
    assert planner.around_everyone(view, 2, grid.cell(2, 8)) != detour


def test_a_claimant_waits_for_its_gap_a_horizon_longer():
    """On one-way lanes a robot without a route waits half a horizon of turns before it steps
    aside; a claimant waits a horizon longer (stepping aside would give its claim up)."""
    grid = grid_of(resolve("warehouse-10-20-10-2-1"), "rotate", "one-way")
    planner = Planner(grid, 10, 1000, exact=False, traffic=Traffic(grid.lanes, make_way=True))
    table = TrajectoryView(grid, 30).table_excluding(())
    cell = grid.cell(30, 61)  # the top aisle
    for waited, plain, claimant in ((4, True, True), (5, False, True), (14, False, True), (15, False, False)):
        planner.waited = waited
        assert (planner.may_wait(table, cell), planner.may_wait(table, cell, claimant=True)) == (plain, claimant)


#: A small floor of one-cell corridors (three rows of shelves): dense enough that robots stall
#: at the crossings and claim their way within a few ticks.
CORRIDORS = """type octile
height 7
width 14
map
..............
.@@@@@.@@@@@@.
..............
.@@@@@.@@@@@@.
..............
.@@@@@.@@@@@@.
..............
"""
CFG = SimConfig(policy="karma", map=CORRIDORS, agents=16, ticks=50, seed=5, make_way=True, strict_swaps=True,
                lanes="one-way", planning_horizon=10, right_of_way=3)


def claimed(cfg: SimConfig):
    """A run, and how many claims its Ticks carried."""
    from karma_dmapf.protocol import messages as m

    count = [0]

    class Sink:
        def on_message(self, msg):
            if type(msg) is m.Tick:
                count[0] += len(msg.claims)

        def on_record(self, record):
            pass

        def finish(self):
            pass

    return simulate(cfg, sink=Sink()), count[0]


def test_claims_change_a_run_and_break_no_rule():
    with_claims, n = claimed(CFG)
    without, none = claimed(replace(CFG, right_of_way=0))
    assert n > 0 and none == 0
    assert with_claims.records != without.records
    assert with_claims.violations == [] and with_claims.departures_line() == ""


@pytest.mark.processes
def test_claims_over_zenoh_equal_the_simulator(tmp_path):
    """The claims travel in the Tick: the agents' runs are the simulator's with them."""
    from tests.test_processes import assert_same, processes

    run, records = processes(CFG, tmp_path, world="claims")
    assert_same(run, records, CFG)


def test_a_claim_may_end_on_a_crossing_and_hold_the_cross_traffic_back():
    grid = grid_of(resolve("warehouse-10-20-10-2-1"), "rotate", "one-way")
    me, crossing, beyond = grid.cell(46, 7), grid.cell(47, 7), grid.cell(48, 7)  # the row is driven east
    assert crossing in grid.no_rest and beyond not in grid.no_rest
    goals, since = {1: grid.cell(52, 7)}, {1: 0}
    assert claims(grid, {1: (me, EAST)}, goals, since, set(), tick=10, after=4) == {
        1: (crossing, beyond, grid.cell(49, 7))}
    assert claims(grid, {1: (me, EAST), 2: (beyond, EAST)}, goals, since, set(), tick=10, after=4) == {
        1: (crossing,)}
