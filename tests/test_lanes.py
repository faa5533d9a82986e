"""One-way lanes: the rule on the shipped maps, a floor that stays strongly connected, searches
that stay optimal and never drive against a lane (Python, exact and compiled, both action
models), the safety checker, the configuration and runs in the simulator and over Zenoh."""

from __future__ import annotations

import random
import subprocess
import sys
from collections import deque
from dataclasses import replace

import pytest
from helpers import assert_valid_route, exhaustive_length, table_from
from hypothesis import given, settings
from hypothesis import strategies as st

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import Grid, grid_of
from karma_dmapf.engine.maps import MapError, parse, resolve, square
from karma_dmapf.engine.safety import check_tick
from karma_dmapf.engine.search import (
    bitset_kernels,
    compiled,
    distances,
    hopeless,
    kernels,
    layered,
    limits,
    min_time,
    search_exact,
    search_fast,
)
from karma_dmapf.engine.traffic.lanes import forbidden_moves
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.engine.types import DIRS, Action, turned
from karma_dmapf.sim.run import simulate


def shelf_map(rng: random.Random, width: int, height: int) -> str:
    """A random MovingAI floor of shelves with corridors one cell wide between them (every third
    row an aisle, gaps at random columns, now and then a shelf cell missing or added)."""
    gaps = {x for x in range(width) if rng.random() < 0.3}
    rows = []
    for r in range(height):
        row = []
        for x in range(width):
            shelf = r % 3 != 0 and x not in gaps and 0 < x < width - 1
            if rng.random() < 0.08:
                shelf = not shelf
            row.append("@" if shelf else ".")
        rows.append("".join(row))
    return f"type octile\nheight {height}\nwidth {width}\nmap\n" + "\n".join(rows) + "\n"


def lane_grid(seed: int, actions: str = "rotate") -> Grid:
    """A one-way grid on a random shelf floor (redrawn until the file is a valid warehouse with a
    one-way corridor)."""
    rng = random.Random(seed)
    while True:
        try:
            floor = parse(shelf_map(rng, rng.randrange(5, 10), rng.randrange(5, 10)), "shelves")
        except MapError:
            continue
        if forbidden_moves(floor, "one-way"):
            return Grid(floor, actions, "one-way")


def reach(grid: Grid, start: int, backwards: bool = False) -> set[int]:
    """Cells reachable from ``start`` by allowed moves (or that reach it)."""
    step = grid.bwd if backwards else grid.fwd
    seen, queue = {start}, deque([start])
    while queue:
        c = queue.popleft()
        for n in step[c * 4:c * 4 + 4]:
            if n >= 0 and n not in seen:
                seen.add(n)
                queue.append(n)
    return seen


def walk_table(rng: random.Random, grid: Grid, depth: int, walkers: int):
    """Other robots' random walks over free neighbours (any direction: the table is arbitrary)."""
    free = grid.spawn_cells
    layers = [dict() for _ in range(depth + 1)]
    for aid in range(1, walkers + 1):
        c = rng.choice(free)
        x, y = grid.xy(c)
        for t in range(depth + 1):
            dx, dy = rng.choice([*DIRS, (0, 0), (0, 0)])
            if grid.is_free(x + dx, y + dy):
                x, y = x + dx, y + dy
            layers[t].setdefault((x, y), aid)
    return table_from(grid, layers)


def test_the_warehouse_aisles_and_gaps_run_one_way_and_alternate():
    floor = resolve("warehouse-10-20-10-2-1")
    grid = Grid(floor, lanes="one-way")
    two_way = Grid(floor)
    c = floor.cell
    # Aisle rows one cell wide between shelf rows: every move along one goes one way only, and
    # the next aisle (three rows further) the other way.
    for y, east in ((floor.height - 2, True), (floor.height - 5, False), (floor.height - 8, True)):
        for x in range(40, 120):
            ahead, back = grid.fwd[c(x, y) * 4 + 1], grid.fwd[c(x, y) * 4 + 3]
            assert (ahead >= 0, back >= 0) == (east, not east), (x, y)
    # The gap columns between shelf blocks alternate north and south.
    north = [grid.fwd[c(x, floor.height - 3) * 4] >= 0 for x in (36, 47, 58, 69)]
    assert north == [True, False, True, False]
    # Open floor stays two-way, and one-way lanes only ever take moves away.
    assert grid.fwd[c(10, 30) * 4 + 1] >= 0 and grid.fwd[c(10, 30) * 4 + 3] >= 0
    assert all(a in (b, -1) for a, b in zip(grid.fwd, two_way.fwd))


def test_the_junctions_of_the_lanes_are_the_crossings_and_the_aisle_mouths():
    """No route rests where an aisle meets cross traffic: on the MovingAI warehouse the cells
    where a gap column crosses an aisle row, and each aisle's two ends on the open floor; never
    a station, a corridor cell or open floor away from the aisles; none on two-way floors."""
    floor = resolve("warehouse-10-20-10-2-1")
    grid = Grid(floor, lanes="one-way")
    c = floor.cell
    aisles = range(1, floor.height - 1, 3)
    gaps = range(36, 135, 11)
    want = {c(x, y) for y in aisles for x in (25, *gaps, 135)}
    assert grid.no_rest == want
    assert not grid.no_rest & set(grid.task_cells) and not grid.no_rest & grid.lane_cells
    assert Grid(floor).no_rest == frozenset() == Grid(square(12), lanes="one-way").no_rest


@pytest.mark.parametrize("name", ["warehouse-10-20-10-2-1", "kiva"])
def test_every_free_cell_reaches_every_other_on_one_way_lanes(name):
    grid = grid_of(resolve(name), "rotate", "one-way")
    free = set(grid.spawn_cells)
    some = grid.spawn_cells[len(free) // 2]
    assert reach(grid, some) == free and reach(grid, some, backwards=True) == free
    # the distance table agrees: every pose reaches a far station, and never faster than two-way
    far = grid.pickup_cells[-1]
    one, two = distances.distances_to_goal(grid, far), distances.distances_to_goal(grid_of(resolve(name)), far)
    assert all(int(a) >= int(b) >= 0 for a, b, s in zip(one, two, range(len(one))) if s >> 2 in free)


def test_the_repair_opens_a_dead_end_and_two_way_or_no_corridors_forbid_nothing():
    # A corridor with one way in: driven one way, its far end could never be left.
    floor = parse("type octile\nheight 5\nwidth 7\nmap\n.......\n.@@@@@.\n.......\n.@@@@@@\n......@\n", "dead end")
    banned = forbidden_moves(floor, "one-way")
    grid = Grid(floor, lanes="one-way")
    free = set(grid.spawn_cells)
    assert banned and reach(grid, grid.spawn_cells[0]) == free == reach(grid, grid.spawn_cells[0], True)
    assert forbidden_moves(floor, "two-way") == frozenset()
    assert forbidden_moves(square(12), "one-way") == frozenset()  # the paper's square has no corridor
    with pytest.raises(ValueError, match="unknown lane rule 'sideways'"):
        Grid(floor, lanes="sideways")


lane_cases = st.builds(lambda seed, depth, walkers: (seed, depth, walkers),
                       st.integers(0, 10**9), st.integers(3, 16), st.integers(0, 8))


def _case(params, actions):
    seed, depth, walkers = params
    rng = random.Random(seed)
    grid = lane_grid(seed, actions)
    table = walk_table(rng, grid, depth, walkers)
    start, goal = rng.choice(grid.spawn_cells), rng.choice(grid.spawn_cells)
    return grid, table, start, rng.randrange(4), goal, rng.choice([depth, max(1, depth - 3), 50])


def _against_lanes(grid: Grid, start: int, heading: int, route) -> bool:
    cells = grid.replay(start, heading, route)[0]
    return any(b != a and b not in grid.fwd[a * 4:a * 4 + 4] for a, b in zip(cells, cells[1:]))


@settings(max_examples=200, deadline=None)
@given(lane_cases, st.sampled_from(["rotate", "4-connected"]), st.sampled_from(["astar", "layered", "exact"]))
def test_searches_on_one_way_lanes_are_optimal_and_never_drive_against_one(params, actions, search):
    if search == "exact" and actions != "rotate":
        return
    grid, table, start, heading, goal, horizon = _case(params, actions)
    eff = min(horizon, table.depth)
    want = exhaustive_length(grid, start, heading, goal, table, horizon)
    if search == "astar":
        got = search_fast(grid, start, heading, goal, table, horizon)
    elif search == "layered":
        got = layered(grid, start, heading, goal, table, eff)
    else:
        got = search_exact(grid, start, heading, goal, table, horizon)
    if hopeless(grid, start, goal, table, eff):
        assert want is None
    assert (got is None) == (want is None)
    if got is not None:
        assert len(got) == want
        assert_valid_route(grid, table, start, heading, goal, got, horizon)
        # replaying a move against a lane would leave the robot standing: the route must not need one
        assert not _against_lanes(grid, start, heading, got)
    if start != goal and want is not None:
        assert min_time(grid, start, heading, goal) <= want


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")
@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_compiled_searches_on_one_way_lanes_return_the_python_routes(actions, monkeypatch):
    monkeypatch.setattr(compiled, "_choice", True)
    phases = {"layered": 0}
    real = bitset_kernels.layered

    def counted(*args):
        phases["layered"] += 1
        return real(*args)

    monkeypatch.setattr(bitset_kernels, "layered", counted)
    rng = random.Random(f"lanes {actions}")
    grid = grid_of(resolve("warehouse-10-20-10-2-1"), actions, "one-way")
    routes = 0
    for i in range(400):
        # a crowded patch of aisles, so that the layered phase is reached too
        table = walk_table(rng, grid, 30, rng.randrange(50, 600))
        start = rng.choice(grid.spawn_cells)
        near = [c for c in grid.spawn_cells if grid.manhattan(c, start) < 25]
        goal = rng.choice(near)
        for after in (limits.LAYERED_AFTER, 1):
            monkeypatch.setattr(limits, "LAYERED_AFTER", after)
            fast = search_fast(grid, start, 1, goal, table, 30)
            compiled.use_compiled(False)
            python = search_fast(grid, start, 1, goal, table, 30)
            compiled.use_compiled(True)
            assert fast == python, f"search {i}: {start}->{goal}"
            if fast is not None:
                routes += 1
                assert not _against_lanes(grid, start, 1, fast)
        if routes >= 40 and phases["layered"] >= 40:
            break
    assert routes >= 40 and phases["layered"] >= 40, (routes, phases)


def test_the_safety_checker_calls_a_move_against_a_lane_illegal():
    floor = resolve("warehouse-10-20-10-2-1")
    grid = grid_of(floor, "rotate", "one-way")
    y = floor.height - 2  # an aisle driven east
    a, b = floor.cell(50, y), floor.cell(51, y)
    assert grid.action_between(a, 1, b, 1) == Action.FORWARD
    assert grid.action_between(b, 3, a, 3) is None
    west = {0: (51, y, 3)}, {0: (50, y, 3)}
    assert [v.kind for v in check_tick(grid, 7, *west)] == ["illegal_move"]
    assert check_tick(grid_of(floor), 7, *west) == []
    assert check_tick(grid, 7, {0: (50, y, 1)}, {0: (51, y, 1)}) == []


def test_the_lane_rule_is_a_setting_with_a_clear_error():
    assert SimConfig(map="kiva", lanes="one-way").to_dict()["lanes"] == "one-way"
    assert "lanes" not in SimConfig().to_dict()  # the paper's configurations keep their digests
    with pytest.raises(ValueError, match="unknown lane rule 'uphill'"):
        SimConfig(lanes="uphill")
    cli = subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", "--lanes", "uphill", "--ticks", "1"],
                         capture_output=True, text=True)
    assert cli.returncode == 2 and "uphill" in cli.stderr and "Traceback" not in cli.stderr


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_a_run_on_one_way_lanes_keeps_to_them(actions):
    cfg = SimConfig(map="warehouse-10-20-10-2-1", agents=120, ticks=60, seed=3, lanes="one-way",
                    actions=actions, make_way=True, strict_swaps=True)
    result = simulate(cfg)
    assert result.violations == [] and result.throughput > 0
    grid = grid_of(resolve(cfg.map), actions, "one-way")
    cell = grid.cell
    moves = 0
    for before, after in zip(result.records, result.records[1:]):
        was = {a.agent: cell(a.x, a.y) for a in before.agents}
        for a in after.agents:
            c, p = cell(a.x, a.y), was[a.agent]
            if c != p:
                moves += 1
                assert c in grid.fwd[p * 4:p * 4 + 4], f"tick {after.tick}: robot {a.agent} against a lane"
    assert moves > 1000


@pytest.mark.processes
def test_one_way_lanes_over_zenoh_equal_the_simulator(tmp_path):
    """The lane rule travels in the Start message: the agents' runs are the simulator's with it,
    which differ from the runs without it."""
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy="karma", map="warehouse-10-20-10-2-1", agents=12, ticks=50, seed=5, lanes="one-way",
                    make_way=True)
    assert simulate(cfg).records != simulate(replace(cfg, lanes="two-way")).records
    run, records = processes(cfg, tmp_path, world="lanes")
    assert_same(run, records, cfg)


@pytest.mark.parametrize("lanes", ["two-way", "one-way"])
def test_a_robot_without_a_route_tries_ever_shorter_legs_on_one_way_lanes(lanes):
    """With make_way, a robot that finds no route to a goal beyond half the horizon tries the
    cell half the horizon along its unobstructed route; on one-way lanes then a quarter and an
    eighth of it, before it would step aside."""
    from karma_dmapf.engine.planning import Planner

    grid = grid_of(resolve("warehouse-10-20-10-2-1"), "rotate", lanes)
    planner = Planner(grid, 50, 1000, exact=False, traffic=Traffic(grid.lanes, make_way=True))
    start, goal = grid.cell(30, 61), grid.cell(70, 61)  # the top aisle, driven east
    asked = []

    def around_everyone(view, me, target):
        asked.append(target)
        return None

    planner.around_everyone = around_everyone

    class View:
        def pose(self, me):
            return start, 1

    assert planner.token_passing(View(), 0, goal, step_aside=False) is None
    along = [min_time(grid, start, 1, c) for c in asked]
    assert asked[0] == goal and along == [40] + ([25, 12, 6] if lanes == "one-way" else [25])
    # a goal within half the horizon: in a corridor, the shorter legs still (the robot ahead
    # rests at the end of its route); elsewhere it would step aside at once
    assert start in grid.lane_cells or lanes == "two-way"
    asked.clear()
    near_goal = grid.cell(50, 61)
    assert planner.token_passing(View(), 0, near_goal, step_aside=False) is None
    along = [min_time(grid, start, 1, c) for c in asked]
    assert along == [20] + ([12, 6] if lanes == "one-way" else [])
    # facing against the aisle: the shortest legs are turns alone, and a route to the cell it
    # stands on was no route (it held still for good, and the queue behind it); they run on to
    # the first cell it drives to
    if lanes == "one-way":
        planner = Planner(grid, 10, 1000, exact=False, traffic=Traffic(grid.lanes, make_way=True))
        planner.around_everyone = around_everyone
        asked.clear()
        View.pose = lambda self, me: (start, 3)
        assert planner.token_passing(View(), 0, goal, step_aside=False) is None
        assert asked == [goal, grid.cell(33, 61), grid.cell(31, 61)]


def test_a_robot_steps_aside_to_the_nearest_cell_it_can_drive_to_not_a_loop_away():
    """Parking candidates rank by unobstructed travel on one-way lanes: in an aisle driven east
    the cells behind a robot are a loop round a shelf block away. On two-way floors the paper's
    ranking order stands (its first free candidate is taken)."""
    from karma_dmapf.engine.planning import Planner
    from karma_dmapf.engine.reservations import Table

    floor = resolve("warehouse-10-20-10-2-1")
    for lanes in ("one-way", "two-way"):
        grid = grid_of(floor, "rotate", lanes)
        planner = Planner(grid, 50, 1000, exact=False, traffic=Traffic(grid.lanes, make_way=True))
        table = Table.empty(grid.cells, 70)
        start = grid.cell(40, floor.height - 2)  # the top aisle, driven east, heading east
        route = planner.parking(table, start, 1)
        cells = grid.replay(start, 1, route)[0]
        if lanes == "one-way":
            assert len(route) <= 3 and grid.xs[cells[-1]] > 40, route
            assert min_time(grid, start, 1, grid.cell(39, floor.height - 2)) > 20  # what it used to drive
        else:
            first = next(c for c in grid.parking_candidates(start))
            assert cells[-1] == first


@pytest.mark.parametrize("lanes", ["one-way", "two-way"])
def test_a_robot_without_a_route_waits_where_nobody_needs_its_cell_on_one_way_lanes(lanes):
    """On one-way lanes a busy robot without a route waits in its cell while nobody's committed
    route needs it, at most half a horizon of turns in a row, and then steps aside as the paper says;
    it steps aside at once where another route crosses its cell. At a crossing every parking
    cell is ahead along a one-way lane: robots were carried past their turn, round a shelf block,
    again and again. A robot on a junction of the lanes never waits there (it blocks the cross
    traffic). Two-way floors step aside as before."""
    from karma_dmapf.engine.planning import WAITING, Planner
    from karma_dmapf.engine.reservations import Trajectory, TrajectoryView

    grid = grid_of(resolve("warehouse-10-20-10-2-1"), "rotate", lanes)
    horizon = 10
    planner = Planner(grid, horizon, 1000, exact=False, traffic=Traffic(grid.lanes, make_way=True))
    planner.around_everyone = lambda view, me, target: None  # no route, whatever the goal
    view = TrajectoryView(grid, 20)
    # one cell before a crossing where its way turns south down a gap
    before, goal = grid.cell(112, 37), grid.cell(113, 30)
    view.update(Trajectory.build(grid, 0, 1, 0, before, 1, ()))

    def turn():
        route = planner.token_passing(view, 0, goal, step_aside=True)
        planner.turn_ended(route)
        return tuple(route)

    routes = [turn() for _ in range(horizon // 2 + 1)]
    if lanes == "one-way":
        assert routes[:-1] == [WAITING] * (horizon // 2)
    assert routes[-1] != WAITING and grid.replay(before, 1, routes[-1])[0][-1] != before
    # another robot's committed route through the cell: step aside at once
    planner.turn_ended(())
    view.update(Trajectory.build(grid, 1, 1, 0, grid.cell(110, 37), 1, (Action.FORWARD,) * 3))
    assert turn() != WAITING
    # on the crossing itself: step aside at once (not onto a junction), whoever needs the cell
    view.remove_agent(1)
    planner.turn_ended(())
    crossing = grid.cell(113, 37)
    assert (lanes == "one-way") == (crossing in grid.no_rest)
    view.update(Trajectory.build(grid, 0, 2, 0, crossing, 1, ()))
    route = turn()
    assert route != WAITING and grid.replay(crossing, 1, route)[0][-1] not in grid.no_rest | {crossing}


def test_a_route_to_a_waypoint_may_not_rest_past_it_the_wrong_way_on_one_way_lanes():
    """The search lets a route pass its goal and rest further on. Past a waypoint at a crossing
    where the way turns off, that drove robots straight on along a one-way lane, a loop round a
    shelf block the wrong way: on one-way lanes such a route counts as none. Resting on the
    waypoint, or past it on the way, stays; so does every route to the target itself, and every
    route on two-way floors."""
    from karma_dmapf.engine.planning import Planner
    from karma_dmapf.engine.search import distances_to_goal

    floor = resolve("warehouse-10-20-10-2-1")
    start, crossing, target = (110, 37), (113, 37), (113, 30)  # heading east; the way turns at x = 113
    for lanes in ("one-way", "two-way"):
        grid = grid_of(floor, "rotate", lanes)
        planner = Planner(grid, 10, 1000, exact=False, traffic=Traffic(grid.lanes, make_way=True))
        s0, goal = grid.cell(*start), grid.cell(*crossing)
        assert planner.aim(s0, 1, grid.cell(*target)) != grid.cell(*target)  # planned to by waypoints
        dist = distances_to_goal(grid, grid.cell(*target))
        turn = min((Action.LEFT, Action.RIGHT), key=lambda a: dist[goal * 4 + turned(1, a)])  # towards the target
        there = [Action.FORWARD] * 3
        straight_on = there + [Action.FORWARD]
        for route, kept in ((there, True), (there + [turn], True), (straight_on, lanes == "two-way")):
            assert (planner.on_the_way(s0, 1, goal, route) is not None) == kept, (lanes, route)
        planner.target = goal  # planning to the target itself: as the search gives it
        assert planner.on_the_way(s0, 1, goal, straight_on) == straight_on


def test_a_busy_robot_steps_aside_towards_its_target_not_past_its_turn():
    """On one-way lanes a busy robot ranks parking cells by travel there and on to its target:
    at a crossing whose way turns off, the nearest cell is straight on, past the turn."""
    from karma_dmapf.engine.planning import Planner
    from karma_dmapf.engine.reservations import Table

    grid = grid_of(resolve("warehouse-10-20-10-2-1"), "rotate", "one-way")
    planner = Planner(grid, 10, 1000, exact=False, traffic=Traffic(grid.lanes, make_way=True))
    crossing, target = grid.cell(113, 37), grid.cell(113, 30)
    table = Table.empty(grid.cells, 20)
    ends = {}
    for aim in (None, target):
        planner.aim(crossing, 1, aim)
        route = planner.parking(table, crossing, 1)
        ends[aim] = grid.replay(crossing, 1, route)[0][-1]
    assert grid.xy(ends[None]) == (114, 37)  # idle: the nearest, straight on
    x, y = grid.xy(ends[target])
    assert x == 113 and 30 <= y < 37  # busy: up the gap, on its way
