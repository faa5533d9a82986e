"""The cap on the shelf area (engine/traffic/shelf_cap.py): which cells it is, who is let in, and that
a run keeps to the cap (in the simulator and over processes)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.grid import grid_of
from karma_dmapf.engine.maps import parse, resolve, square
from karma_dmapf.engine.tasks import spawn_agents
from karma_dmapf.engine.traffic.shelf_cap import may_work, shelf_area, steps_to_shelf_area
from karma_dmapf.engine.types import Status
from karma_dmapf.sim.run import simulate

#: Two blocks of shelves on the left, open floor on the right (x 9 to 15).
FLOOR = """type octile
height 7
width 16
map
................
.@@@.@@@........
................
.@@@.@@@........
................
.@@@.@@@........
................
"""
#: Eight robots on the open floor, none in the shelf area.
OUTSIDE = Layout(agents=tuple((x, y, 0) for x in (11, 13) for y in (0, 2, 4, 6)), spawn_tasks=True)
CFG = SimConfig(policy="karma", map=FLOOR, agents=8, ticks=60, seed=3, make_way=True, strict_swaps=True,
                planning_horizon=20, shelf_cap=3)


def test_the_shelf_area_is_every_cell_beside_a_shelf_or_diagonal_to_one():
    floor = parse(FLOOR)
    area = shelf_area(floor)
    assert area == {floor.cell(x, y) for x in range(9) for y in range(7) if floor.cell(x, y) not in floor.blocked}
    assert set(floor.pickups) <= area
    warehouse = resolve("warehouse-10-20-10-2-1")
    assert set(warehouse.pickups) <= shelf_area(warehouse) and len(shelf_area(warehouse)) == 2771
    # the outer wall is no shelf: the paper's square has no shelf area
    assert shelf_area(square(12)) == frozenset()
    assert steps_to_shelf_area(floor)[floor.cell(9, 3)] == 1 and steps_to_shelf_area(floor)[floor.cell(15, 0)] == 7


def test_robots_outside_are_let_in_while_there_is_room_the_nearest_first():
    floor = parse(FLOOR)
    c = floor.cell
    inside = [(1, c(0, 0)), (2, c(4, 3))]
    outside = [(3, c(15, 3)), (4, c(10, 3)), (5, c(12, 0)), (6, c(12, 6))]
    # two in, one busy: room for one more under a cap of 4, the nearest of those outside
    assert may_work(floor, 4, inside + outside, [(7, c(14, 1))]) == {1, 2, 4}
    # ties (5 and 6 are as far): the lower id; no room: only those already in
    assert may_work(floor, 5, inside + outside, [(7, c(14, 1))]) == {1, 2, 4, 5}
    assert may_work(floor, 3, inside + outside, [(7, c(14, 1))]) == {1, 2}
    assert may_work(floor, 1, inside + outside, []) == {1, 2}  # those in always work
    assert may_work(floor, 0, inside + outside, []) == {1, 2, 3, 4, 5, 6}  # no cap
    assert may_work(square(8), 1, [(1, 9), (2, 10)], [(3, 11)]) == {1, 2}  # no shelf area: no cap


def in_or_bound_for(record, area) -> int:
    """Robots with a task, and idle robots standing in the shelf area, in one tick's record."""
    return sum(1 for a in record.agents if a.status != Status.IDLE or (a.x, a.y) in area)


@pytest.mark.parametrize("tasks", ["delivery", "lifelong"])
def test_a_robot_outside_gets_work_only_while_there_is_room_inside(tasks):
    floor = parse(FLOOR)
    area = {divmod(c, floor.height) for c in shelf_area(floor)}
    cfg = replace(CFG, tasks=tasks)
    capped = simulate(cfg, layout=OUTSIDE)
    assert capped.violations == [] and capped.metrics["Completed Tasks"] >= 3
    counts = [in_or_bound_for(r, area) for r in capped.records]
    assert max(counts) == 3
    for before, now in zip(capped.records, capped.records[1:]):
        was = {a.agent: a for a in before.agents}
        let_in = [a.agent for a in now.agents if a.status != Status.IDLE and was[a.agent].status == Status.IDLE
                  and (was[a.agent].x, was[a.agent].y) not in area]
        assert len(let_in) <= max(0, 3 - in_or_bound_for(before, area)), now.tick
    worked = {a.agent for r in capped.records for a in r.agents if a.status != Status.IDLE}
    assert 3 <= len(worked) < 8
    free = simulate(replace(cfg, shelf_cap=0), layout=OUTSIDE)
    assert max(in_or_bound_for(r, area) for r in free.records) == 8


def test_robots_spawn_within_the_cap():
    grid = grid_of(resolve("warehouse-10-20-10-2-1"), "rotate", "one-way")
    area = shelf_area(grid.map)
    capped = spawn_agents(grid, 1000, np.random.default_rng(1), 400, area)
    assert sum(c in area for c, _ in capped) == 400 and len({c for c, _ in capped}) == 1000
    assert sum(c in area for c, _ in spawn_agents(grid, 1000, np.random.default_rng(1))) > 400
    # no room left outside: the rest spawn anywhere
    small = grid_of(parse(FLOOR))
    crowded = spawn_agents(small, 80, np.random.default_rng(1), 10, shelf_area(small.map))
    assert len({c for c, _ in crowded}) == 80
    # a run's first tick keeps to it too
    floor = parse(FLOOR)
    first = simulate(replace(CFG, ticks=1)).records[0]
    assert in_or_bound_for(first, {divmod(c, floor.height) for c in shelf_area(floor)}) <= 3


def test_a_bad_cap_is_refused():
    with pytest.raises(ValueError, match="shelf_cap must be between 0 and 1000000"):
        SimConfig(shelf_cap=-1)
    with pytest.raises(ValueError, match="shelf_cap must be an integer"):
        SimConfig(shelf_cap=2.5)
    from karma_dmapf.sim.fleet import Fleet

    with pytest.raises(ValueError, match="the host's to cap"):  # goals from outside: the host decides
        Fleet("kiva", starts=[(1, 31)], shelf_cap=3)


@pytest.mark.processes
def test_the_cap_over_zenoh_equals_the_simulator(tmp_path):
    """The coordinator applies the cap; the agents' runs are the simulator's with the cap."""
    from tests.test_processes import assert_same, processes

    run, records = processes(CFG, tmp_path, world="shelfcap")
    assert_same(run, records, CFG)
