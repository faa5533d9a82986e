"""Maps as data: the shipped warehouse maps, bad map files, obstacles never entered, every
table keyed by the map, and runs on a shelf map in the simulator and over processes."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import Grid, grid_for
from karma_dmapf.engine.maps import MapError, parse, resolve
from karma_dmapf.engine.safety import check_tick
from karma_dmapf.engine.search import min_time
from karma_dmapf.engine.tasks import spawn_agents
from karma_dmapf.sim.run import simulate

KIVA_ROWS = 33


def test_the_kiva_map_is_rhcrs_layout():
    m = resolve("kiva")
    assert (m.width, m.height, m.free) == (46, 33, 1278)
    assert len(m.blocked) == 240 and len(m.pickups) == 480 and len(m.deliveries) == len(m.homes) == 192
    assert not set(m.pickups) & m.blocked and not set(m.homes) & m.blocked
    # the file's first row is the top of the floor (y = H - 1): its second row starts ".rr.rr.eeee"
    assert m.cell(1, KIVA_ROWS - 2) in m.homes and m.cell(7, KIVA_ROWS - 2) in m.pickups


def test_the_movingai_warehouse_map():
    m = resolve("warehouse-10-20-10-2-1")
    assert (m.width, m.height, m.free) == (161, 63, 5699)
    assert m.homes == () and m.pickups == m.deliveries
    grid = grid_for(SimConfig(map="warehouse-10-20-10-2-1", agents=10))
    # every station lies beside a shelf, none on the outer wall's inner ring of open floor only
    for c in m.pickups[:200]:
        assert any(grid.fwd[c * 4 + h] < 0 for h in range(4))


MOVINGAI = "type octile\nheight {h}\nwidth {w}\nmap\n{rows}\n"


def movingai(rows: list[str]) -> str:
    return MOVINGAI.format(h=len(rows), w=len(rows[0]), rows="\n".join(rows))


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("hello\n", "neither a MovingAI map"),
    ("type octile\nheight 2\nwidth 3\nmap\n...\n", "says 2 rows, the map has 1"),
    ("type octile\nheight 1\nwidth 3\nmap\n....\n", "has 4 cells, the header says 3"),
    ("type octile\nheight x\nwidth 3\nmap\n...\n", "height must be a whole number"),
    ("type octile\nwidth 3\nmap\n...\n", "needs 'height H'"),
    (movingai(["TTTT", "T.xT", "TTTT"]), "unknown character 'x' in row 2, column 3"),
    (movingai(["TTT", "TTT"]), "no free cell"),
    (movingai(["TTTTT", "T...T", "TTTTT"]), "no free cell lies beside a shelf"),
    ("3,5\n2\n2\n5\ne.@.e\nr.@.r\n..@..\n", "2 station\\(s\\) cannot reach the others"),
    ("2,3\n1\n1\n5\n.e.\n", "says 2 rows, the map has 1"),
    ("2,3\n1\n1\n5\n.e.\n...\n", "needs endpoints 'e' and home cells 'r'"),
    ("2,3\nx\n1\n5\n.e.\n..r\n", "line 2 must be a count"),
    ("2,3\n1\n1\n5\n.e.\n.@.\n.r.\n", "says 2 rows, the map has 3"),
])
def test_bad_maps_are_named_in_one_line(text, message):
    with pytest.raises(MapError, match=message) as err:
        parse(text, "m.map")
    assert "\n" not in str(err.value) and str(err.value).startswith("m.map: ")


def test_sealed_pockets_count_as_obstacles():
    # the free cell at the right, walled off, can never be reached: no robot may spawn there
    m = parse(movingai(["TTTTTTT", "T...TTT", "T.T.T.T", "TTTTTTT"]), "pocket")
    sealed = m.cell(5, 1)
    assert sealed in m.blocked and sealed not in m.pickups and m.free == 5


@pytest.mark.parametrize("args, message", [
    (["--map", "no-such-map"], "neither a built-in map"),
    (["--map", "{bad}"], "unknown character"),
    (["--map", "kiva", "--agents", "1279"], "do not fit on the 1278 free cells"),
])
def test_karma_sim_refuses_a_bad_map_in_one_line(tmp_path, args, message):
    bad = tmp_path / "bad.map"
    bad.write_text(movingai(["TTTT", "T.?T", "TTTT"]))
    args = [str(bad) if a == "{bad}" else a for a in args]
    done = subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", *args, "--ticks", "1", "--seeds", "1"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_a_scenario_names_a_map_file_beside_it(tmp_path):
    from karma_dmapf.sim.scenario import ScenarioError, load_scenario_file

    (tmp_path / "floor.map").write_text(movingai(["TTTTTT", "T....T", "T.TT.T", "T....T", "TTTTTT"]))
    (tmp_path / "s.toml").write_text('map = "floor.map"\nagents = 3\nticks = 5\n')
    data, _, _ = load_scenario_file(str(tmp_path / "s.toml"))
    assert SimConfig(**data).world_map.free == 10
    (tmp_path / "t.toml").write_text('map = "missing.map"\n')
    with pytest.raises(ScenarioError, match="neither a built-in map nor a file|neither a built-in map"):
        load_scenario_file(str(tmp_path / "t.toml"))


def test_tables_are_keyed_by_the_map_not_its_size():
    # two 5x4 floors, one with a wall across the middle but a gap at the top: the way round differs
    open_floor = parse(movingai(["TTTTT", "T...T", "T.T.T", "T...T"]), "a")
    walled = parse(movingai(["TTTTT", "T...T", "TTT.T", "T...T"]), "b")
    ga, gb = Grid(open_floor), Grid(walled)
    start, goal = ga.cell(1, 0), ga.cell(1, 2)
    assert min_time(ga, start, 0, goal) == 2
    assert min_time(gb, start, 0, goal) > 2  # not the open floor's table


def test_robots_spawn_on_home_cells_while_there_are_enough():
    grid = grid_for(SimConfig(map="kiva", agents=10))
    homes = set(grid.map.homes)
    assert all(c in homes for c, _ in spawn_agents(grid, 192, np.random.default_rng(1)))
    assert not all(c in homes for c, _ in spawn_agents(grid, 300, np.random.default_rng(1)))
    assert not any(c in grid.blocked for c, _ in spawn_agents(grid, 1278, np.random.default_rng(1)))


def test_a_forward_move_into_an_obstacle_goes_nowhere_and_the_checker_reports_an_entry():
    m = parse(movingai(["TTTTT", "T...T", "T.T.T", "T...T"]), "m")
    g = Grid(m)
    below = g.cell(2, 0)  # the shelf is at (2, 1)
    assert g.move(below, 0, 3) == (below, 0)
    (v, *rest) = check_tick(g, 1, {1: (2, 0, 0)}, {1: (2, 1, 0)})
    assert v.kind == "obstacle" and v.cell == (2, 1)
    assert [r.kind for r in rest] == ["illegal_move"]


@pytest.mark.parametrize("policy", ["token_passing", "egoistic", "karma"])
def test_a_run_on_the_kiva_map(policy):
    cfg = SimConfig(policy=policy, map="kiva", agents=60, ticks=60, seed=3)
    grid = grid_for(cfg)
    r = simulate(cfg)
    assert r.violations == [] and r.metrics["Completed Tasks"] > 0
    pickups, deliveries = set(grid.pickup_cells), set(grid.delivery_cells)
    for rec in r.records:
        assert not any(grid.cell(a.x, a.y) in grid.blocked for a in rec.agents)
        for ev in rec.tasks:
            if ev.kind == "spawned":
                assert ev.a in pickups and ev.b in deliveries
    assert r.throughput == r.metrics["Completed Tasks"] / 60


@pytest.mark.processes
@pytest.mark.parametrize("compiled", [False, True])
def test_agents_over_zenoh_on_the_kiva_map_equal_the_simulator(compiled, tmp_path):
    """The map travels in the Start message: the agents are started with nothing but their id
    (and, if asked, plan with the compiled kernels: the simulator's routes either way)."""
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy="karma", map="kiva", agents=12, ticks=40, seed=5)
    run, records = processes(cfg, tmp_path, world=f"kiva-{compiled}", hub=True,
                             agent_args=["--compiled-search"] if compiled else None)
    assert_same(run, records, cfg)


@pytest.mark.processes
@pytest.mark.heavy
def test_a_hundred_agent_processes_on_the_kiva_map_equal_the_simulator(tmp_path):
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy="karma", map="kiva", agents=100, ticks=50, seed=5)
    run, records = processes(cfg, tmp_path, world="kiva100", hub=True)
    assert_same(run, records, cfg)


@pytest.mark.parametrize("lanes", ["two-way", "one-way"])
@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_a_far_goal_is_driven_to_leg_by_leg_through_waypoints_that_stay_put(actions, lanes):
    """A goal beyond the horizon is planned to through a cell about half the horizon along the
    unobstructed route, the same cell while its robot drives that route (one distance table per
    leg, not one per tick), never beyond the horizon; a goal within the horizon is its own. On
    one-way lanes the same from half the horizon on."""
    from karma_dmapf.engine.grid import STRIDE
    from karma_dmapf.engine.planning import waypoint
    from karma_dmapf.engine.search import distances_to_goal

    grid = Grid(resolve("warehouse-10-20-10-2-1"), actions, lanes)
    horizon, free = 50, [c for c in range(grid.cells) if c not in grid.blocked]
    reach = horizon // 2 if lanes == "one-way" else horizon
    rng = np.random.default_rng(4)
    legs = 0
    for _ in range(20):
        start, goal = (int(c) for c in rng.choice(free, 2, replace=False))
        dist = distances_to_goal(grid, goal)
        s = start * 4 + int(rng.integers(4))
        seen = []
        while dist[s] > 0:
            wp = waypoint(grid, s >> 2, s & 3, goal, horizon)
            if dist[s] <= reach:
                assert wp == goal
            else:
                ahead = min_time(grid, s >> 2, s & 3, wp)
                # half the horizon along the route, give or take a stride (and the turns it takes on the cell)
                assert horizon // 2 - horizon // 8 - 2 < ahead <= horizon // 2
                seen.append(wp)
            s = next(n for n in (grid.succ[s * STRIDE + a] for a in grid.actions) if dist[n] == dist[s] - 1)
        # each waypoint holds for horizon // 8 steps of its robot (the first and the last, before the goal
        # itself is within reach, maybe fewer)
        runs = [len(list(g)) for _, g in __import__("itertools").groupby(seen)]
        assert all(r == horizon // 8 for r in runs[1:-1]), runs
        legs += len(runs)
    assert legs >= 20


def test_a_robot_stuck_behind_an_idle_one_is_reported_and_make_way_frees_it():
    # 8x8 with 25 robots (39 % of the cells): under token passing an idle robot sits on agent 7's
    # pickup for good, since token passing never asks idle robots to move
    cfg = SimConfig(policy="token_passing", grid=6, agents=25, ticks=300, seed=4)
    r = simulate(cfg)
    assert r.stuck == [{"agent": 7, "since": 66, "until": None}] and r.stuck_at_end == 1
    fixed = simulate(SimConfig(**{**cfg.to_dict(), "make_way": True}))
    assert fixed.stuck_at_end == 0 and fixed.starving == [] and fixed.violations == []


def test_stuck_robots_that_get_going_again_are_reported_with_the_tick():
    r = simulate(SimConfig(policy="token_passing", grid=6, agents=25, ticks=300, seed=5))
    assert r.stuck and all(e["until"] is not None and e["until"] > e["since"] for e in r.stuck)
    assert r.stuck_at_end == 0


@pytest.mark.processes
@pytest.mark.parametrize("policy", ["token_passing", "egoistic"])
def test_make_way_over_zenoh_equals_the_simulator(policy, tmp_path):
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy=policy, grid=6, agents=20, ticks=60, seed=4, make_way=True)
    run, records = processes(cfg, tmp_path, world=f"mw-{policy}")
    assert_same(run, records, cfg)
    if policy == "token_passing":  # token passing now asks idle robots to make way, and they do
        idle, yields = 6, 8  # fields of a negotiation record
        assert any(n[idle] and n[yields] for r in records for n in r["negotiations"])


@pytest.mark.processes
def test_strict_swaps_over_zenoh_equal_the_simulator(tmp_path):
    """The setting travels in the Start message: the agents' runs are the simulator's with it,
    which differ from the runs without it."""
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy="karma", grid=6, agents=20, ticks=60, seed=4, make_way=True, strict_swaps=True)
    assert simulate(cfg).records != simulate(replace(cfg, strict_swaps=False)).records
    run, records = processes(cfg, tmp_path, world="strict-swaps")
    assert_same(run, records, cfg)


def test_lifelong_mapf_gives_every_robot_a_new_goal_as_it_reaches_one():
    cfg = SimConfig(policy="karma", map="kiva", agents=40, ticks=80, seed=2, tasks="lifelong", make_way=True)
    grid = grid_for(cfg)
    r = simulate(cfg)
    assert r.violations == [] and r.stuck_at_end == 0
    spawned = [ev for rec in r.records for ev in rec.tasks if ev.kind == "spawned"]
    assert spawned and all(ev.a == ev.b and ev.a in grid.task_cells for ev in spawned)  # a goal, not a trip
    assigned = {ev.task: rec.tick for rec in r.records for ev in rec.tasks if ev.kind == "assigned"}
    spawned_at = {ev.task: rec.tick for rec in r.records for ev in rec.tasks if ev.kind == "spawned"}
    assert all(assigned[t] == spawned_at[t] for t in assigned)  # handed out the tick it is drawn
    # nobody idles: each robot holds a goal at the end of every tick (a delivered one is replaced at once)
    for rec in r.records[1:]:
        assert all(a.status != 0 for a in rec.agents)
    assert r.throughput == r.metrics["Completed Tasks"] / cfg.ticks > 0.5


@pytest.mark.processes
def test_lifelong_mapf_over_zenoh_equals_the_simulator(tmp_path):
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy="egoistic", map="kiva", agents=10, ticks=40, seed=3, tasks="lifelong")
    run, records = processes(cfg, tmp_path, world="lifelong")
    assert_same(run, records, cfg)


def test_lifelong_mapf_needs_keyed_streams():
    with pytest.raises(ValueError, match="lifelong tasks need keyed streams"):
        SimConfig(tasks="lifelong", streams="reference")


@pytest.mark.processes
def test_a_map_file_travels_in_the_start_message(tmp_path):
    """karma-demo --map FILE: the coordinator reads the file, the agents get it in the Start."""
    from pathlib import Path

    from tests.test_processes import assert_same, processes

    text = (Path(__file__).parent / "data" / "floor.map").read_text()
    cfg = SimConfig(policy="utilitarian", map=text, agents=4, ticks=30, seed=1)
    run, records = processes(cfg, tmp_path, world="filemap")
    assert_same(run, records, cfg)
    assert run["config"]["map"] == text
