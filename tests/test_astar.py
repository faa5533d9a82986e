"""Space-time A*: optimal reach-then-rest routes, reference-exact tie-breaking, sound pruning."""

from __future__ import annotations

import random

import pytest
from helpers import (
    assert_valid_route,
    avoiding_case,
    avoiding_cases,
    exhaustive_length,
    literal_reference_astar,
    random_table,
    swaps_with,
    table_from,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.search import hopeless, min_time, search_exact, search_fast

instances = st.builds(
    lambda seed, size, depth, walkers: (seed, size, depth, walkers),
    st.integers(0, 10**9), st.sampled_from([3, 4, 5, 6]), st.integers(3, 16), st.integers(0, 8))


def _case(params):
    seed, size, depth, walkers = params
    rng = random.Random(seed)
    grid = Grid(size)
    table = random_table(rng, grid, depth, walkers)
    start, goal = rng.randrange(grid.cells), rng.randrange(grid.cells)
    return grid, table, start, rng.randrange(4), goal, rng.choice([depth, max(1, depth - 3), 50])


@settings(max_examples=250, deadline=None)
@given(instances)
def test_fast_search_is_optimal_against_exhaustive_search(params):
    grid, table, start, heading, goal, horizon = _case(params)
    want = exhaustive_length(grid, start, heading, goal, table, horizon)
    got = search_fast(grid, start, heading, goal, table, horizon)
    assert (got is None) == (want is None)
    if got is not None:
        assert len(got) == want
        assert_valid_route(grid, table, start, heading, goal, got, horizon)


@settings(max_examples=250, deadline=None)
@given(instances)
def test_exact_search_reproduces_the_reference_heap_order(params):
    grid, table, start, heading, goal, horizon = _case(params)
    lit = literal_reference_astar(grid, start, heading, goal, table, horizon)
    want = None if lit is None else grid.route([c for c, _ in lit], [h for _, h in lit])
    assert search_exact(grid, start, heading, goal, table, horizon) == want


@settings(max_examples=300, deadline=None)
@given(instances)
def test_hopeless_is_only_said_of_searches_without_a_route(params):
    grid, table, start, heading, goal, horizon = _case(params)
    if hopeless(grid, start, goal, table, min(horizon, table.depth)):
        assert exhaustive_length(grid, start, heading, goal, table, horizon) is None


def test_min_time_counts_turns_and_moves():
    grid = Grid(7)
    c = grid.cell
    assert min_time(grid, c(1, 1), 1, c(4, 1)) == 3  # facing east: three moves
    assert min_time(grid, c(1, 1), 3, c(4, 1)) == 5  # facing west: two turns first
    assert min_time(grid, c(1, 1), 0, c(2, 2)) == 3  # north, turn, east
    assert min_time(grid, c(3, 3), 2, c(3, 3)) == 0


def test_resting_on_a_goal_that_is_taken_later_means_moving_on():
    # The goal (3,1) is free until t = 4, then taken: reach it, then rest elsewhere.
    grid = Grid(5)
    layers = [dict() for _ in range(11)]
    for t in range(4, 11):
        layers[t][(3, 1)] = 9
    table = table_from(grid, layers)
    route = search_fast(grid, grid.cell(1, 1), 1, grid.cell(3, 1), table, 10)
    cells, _ = grid.replay(grid.cell(1, 1), 1, route)
    assert grid.cell(3, 1) in cells and cells[-1] != grid.cell(3, 1)
    assert len(route) == exhaustive_length(grid, grid.cell(1, 1), 1, grid.cell(3, 1), table, 10)


def test_a_goal_held_for_the_whole_horizon_has_no_route():
    grid = Grid(5)
    table = table_from(grid, [{(3, 3): 4} for _ in range(21)])
    assert search_fast(grid, grid.cell(1, 1), 0, grid.cell(3, 3), table, 20) is None
    assert search_exact(grid, grid.cell(1, 1), 0, grid.cell(3, 3), table, 20) is None
    assert hopeless(grid, grid.cell(1, 1), grid.cell(3, 3), table, 20)


@settings(max_examples=300, deadline=None)
@given(instances)
def test_layered_search_is_exact(params):
    from karma_dmapf.engine.search import layered
    grid, table, start, heading, goal, horizon = _case(params)
    eff = min(horizon, table.depth)
    want = exhaustive_length(grid, start, heading, goal, table, horizon)
    got = layered(grid, start, heading, goal, table, eff)
    assert (got is None) == (want is None)
    if got is not None:
        assert len(got) == want
        assert_valid_route(grid, table, start, heading, goal, got, horizon)


@settings(max_examples=200, deadline=None)
@given(instances)
def test_early_proofs_and_the_layered_hand_over_change_no_answer(params):
    from karma_dmapf.engine.search import limits
    grid, table, start, heading, goal, horizon = _case(params)
    saved = limits.PROOF_AFTER, limits.LAYERED_AFTER
    try:
        limits.PROOF_AFTER, limits.LAYERED_AFTER = 1, 2
        fast = search_fast(grid, start, heading, goal, table, horizon)
        exact = search_exact(grid, start, heading, goal, table, horizon)
    finally:
        limits.PROOF_AFTER, limits.LAYERED_AFTER = saved
    want = exhaustive_length(grid, start, heading, goal, table, horizon)
    assert (fast is None) == (want is None) and (fast is None or len(fast) == want)
    lit = literal_reference_astar(grid, start, heading, goal, table, horizon)
    assert exact == (None if lit is None else grid.route([c for c, _ in lit], [h for _, h in lit]))


@pytest.mark.parametrize("floor, model", [(7, "rotate"), ("kiva", "rotate"), ("kiva", "4-connected")])
def test_min_time_without_a_table_is_the_tables_number(floor, model):
    # min_time answers from the goal's distance table when one is cached, else by a
    # point-to-point search: both must give the same number for every pose
    from karma_dmapf.engine.grid import grid_of
    from karma_dmapf.engine.maps import resolve
    from karma_dmapf.engine.search import distances

    grid = grid_of(resolve(floor) if isinstance(floor, str) else floor, model)
    rng = random.Random(5)
    for _ in range(200):
        a, b, h = rng.choice(grid.spawn_cells), rng.choice(grid.spawn_cells), rng.randrange(4)
        distances._DIST_CACHE.pop((grid.key, b), None)
        without = min_time(grid, a, h, b)
        assert (grid.key, b) not in distances._DIST_CACHE  # the question built no table
        assert without == distances.distances_to_goal(grid, b)[a * 4 + h] == min_time(grid, a, h, b)


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_strict_swaps_bar_the_swaps_the_papers_table_lets_through(actions):
    """Where the avoided path shares a cell with a third robot, the swap rule misses swaps with it:
    searches on such tables do swap with it. With the bans, the same searches never do, and stay
    optimal (against the exhaustive search, which honours the bans) and valid."""
    holes = cases = 0
    for cases, (args, hole) in enumerate(avoiding_cases(5, actions, [4, 5, 6], range(6, 16)), 1):
        if not hole and cases % 20:
            continue  # every hole, and every 20th case besides, is checked strictly
        holes += hole
        grid, table, path, start, heading, goal, horizon = avoiding_case(*args, strict=True)
        want = exhaustive_length(grid, start, heading, goal, table, horizon)
        for search in [search_fast] + ([] if grid.four else [search_exact]):
            got = search(grid, start, heading, goal, table, horizon)
            assert (got is None) == (want is None)
            if got is not None:
                assert len(got) == want
                assert_valid_route(grid, table, start, heading, goal, got, horizon)
                assert not swaps_with(grid, start, heading, got, path)
        if holes == 8:
            break
    assert holes >= 8, f"{holes} holes in {cases} cases"


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
@pytest.mark.parametrize("crowded", [False, True])
def test_a_goal_out_of_reach_has_no_route(actions, crowded):
    """A floor split in two by a wall: no search from one half reaches the other (an empty table
    once followed the distance table down forever)."""
    from karma_dmapf.engine.maps import parse
    from karma_dmapf.engine.reservations import Table

    grid = Grid(parse("type octile\nheight 3\nwidth 5\nmap\n..@..\n..@..\n..@..\n", "split"), actions)
    table = Table.empty(grid.cells, 12)
    if crowded:
        table.write_path([grid.cell(1, 0)], 7, only_free=False)
    start, goal = grid.cell(0, 1), grid.cell(4, 1)
    assert search_fast(grid, start, 0, goal, table, 12) is None
    assert min_time(grid, start, 0, goal) == -1
