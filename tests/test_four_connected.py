"""The second action model: 4-connected moves without rotation (MovingAI, POGEMA), beside the
paper's rotate/forward/wait robots: optimal searches, the move rule, the safety checker, the
protocol checks, and runs in the simulator, over processes and inside POGEMA."""

from __future__ import annotations

import random
import subprocess
import sys
import warnings

import pytest
from helpers import assert_valid_route, exhaustive_length, table_from
from hypothesis import given, settings
from hypothesis import strategies as st

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import Grid, grid_for
from karma_dmapf.engine.maps import parse
from karma_dmapf.engine.safety import check_tick
from karma_dmapf.engine.search import hopeless, layered, limits, min_time, search_exact, search_fast
from karma_dmapf.engine.types import Action
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import World, problem
from karma_dmapf.sim.run import simulate

#: A small floor with shelves (MovingAI format): corridors one cell wide between them.
SHELVES = parse("type octile\nheight 6\nwidth 7\nmap\n.......\n.@@.@@.\n.......\n.@@.@@.\n.......\n...@...\n")


def _walk_table(rng: random.Random, grid: Grid, depth: int, walkers: int):
    """Random walkers over free cells (4-connected steps), at most one per cell and layer."""
    free = grid.spawn_cells
    layers = [dict() for _ in range(depth + 1)]
    for aid in range(1, walkers + 1):
        c = rng.choice(free)
        for t in range(depth + 1):
            if rng.random() < 0.5:
                n = grid.fwd[c * 4 + rng.randrange(4)]
                if n >= 0:
                    c = n
            layers[t].setdefault(grid.xy(c), aid)
    return table_from(grid, layers)


instances = st.builds(
    lambda seed, floor, depth, walkers: (seed, floor, depth, walkers),
    st.integers(0, 10**9), st.sampled_from([3, 4, 5, 6, "shelves"]), st.integers(3, 16), st.integers(0, 8))


def _case(params):
    seed, floor, depth, walkers = params
    rng = random.Random(seed)
    grid = Grid(SHELVES if floor == "shelves" else floor, "4-connected")
    table = _walk_table(rng, grid, depth, walkers)
    start, goal = rng.choice(grid.spawn_cells), rng.choice(grid.spawn_cells)
    return grid, table, start, rng.randrange(4), goal, rng.choice([depth, max(1, depth - 3), 50])


@settings(max_examples=250, deadline=None)
@given(instances, st.sampled_from(["astar", "layered"]))
def test_both_searches_are_optimal_against_exhaustive_search(params, search):
    grid, table, start, heading, goal, horizon = _case(params)
    eff = min(horizon, table.depth)
    want = exhaustive_length(grid, start, heading, goal, table, horizon)
    if search == "astar":
        got = search_fast(grid, start, heading, goal, table, horizon)
    else:
        got = layered(grid, start, heading, goal, table, eff)
        if hopeless(grid, start, goal, table, eff):  # the relaxation holds for these moves too
            assert want is None
    assert (got is None) == (want is None)
    if got is not None:
        assert len(got) == want
        assert_valid_route(grid, table, start, heading, goal, got, horizon)


@settings(max_examples=150, deadline=None)
@given(instances)
def test_early_proofs_and_the_layered_hand_over_change_no_answer(params):
    grid, table, start, heading, goal, horizon = _case(params)
    want = search_fast(grid, start, heading, goal, table, horizon)
    saved = limits.PROOF_AFTER, limits.LAYERED_AFTER
    try:
        limits.PROOF_AFTER, limits.LAYERED_AFTER = 1, 2
        early = search_fast(grid, start, heading, goal, table, horizon)
    finally:
        limits.PROOF_AFTER, limits.LAYERED_AFTER = saved
    assert (early is None) == (want is None)
    if want is not None:
        assert len(early) == len(want)


def test_moves_go_any_way_without_turning_and_the_minimum_time_is_manhattan():
    grid = Grid(7, "4-connected")
    c = grid.cell
    assert grid.move(c(3, 3), 2, Action.MOVE_N) == (c(3, 4), 2)
    assert grid.move(c(3, 3), 2, Action.MOVE_W) == (c(2, 3), 2)
    assert grid.move(c(0, 3), 1, Action.MOVE_W) == (c(0, 3), 1)  # off the floor: stays put
    assert min_time(grid, c(1, 1), 3, c(4, 1)) == 3  # facing west does not matter
    assert min_time(grid, c(1, 1), 0, c(3, 4)) == 5
    assert min_time(Grid(7), c(1, 1), 3, c(4, 1)) == 5  # a rotating robot turns twice first
    assert grid.key != Grid(7).key  # distance tables are kept apart
    blocked = Grid(SHELVES, "4-connected")
    assert blocked.move(blocked.cell(0, 4), 0, Action.MOVE_E) == (blocked.cell(0, 4), 0)  # a shelf
    assert blocked.travel_table()[0][3 + blocked.width - 1][2 + blocked.height - 1] == 5
    with pytest.raises(ValueError, match="rotating robots"):
        search_exact(grid, c(1, 1), 0, c(3, 3), table_from(grid, [{}] * 5), 4)
    with pytest.raises(ValueError, match="unknown action model"):
        Grid(7, "hex")


def test_a_turn_is_an_illegal_move_for_a_robot_without_orientation():
    grid = Grid(7, "4-connected")
    assert check_tick(grid, 3, {1: (2, 2, 0)}, {1: (2, 3, 0)}) == []
    assert [v.kind for v in check_tick(grid, 3, {1: (2, 2, 0)}, {1: (2, 2, 1)})] == ["illegal_move"]
    assert [v.kind for v in check_tick(Grid(7), 3, {1: (2, 2, 0)}, {1: (3, 2, 0)})] == ["illegal_move"]


def test_the_protocol_takes_only_the_run_models_action_codes():
    rotating = World.of(SimConfig(grid=5, agents=4))
    four = World.of(SimConfig(grid=5, agents=4, actions="4-connected"))

    def traj(actions):
        return m.Trajectory(sender=1, agent=1, tick=0, seq=1, version=1, t0=0, x=2, y=2, heading=0, actions=actions)

    assert problem(traj([0, 1, 2, 3]), rotating, None) is None
    assert "not one of 0, 4, 5, 6, 7" in problem(traj([0, 1]), four, None)[1]
    assert problem(traj([4, 7, 0]), four, None) is None
    assert "not one of 0, 1, 2, 3" in problem(traj([5]), rotating, None)[1]


def test_four_connected_moves_need_the_fast_planner():
    with pytest.raises(ValueError, match="need the fast planner"):
        SimConfig(actions="4-connected", streams="reference")
    with pytest.raises(ValueError, match="unknown action model"):
        SimConfig(actions="diagonal")
    # only a non-default model appears in a configuration's mapping (the paper's digests stay)
    assert "actions" not in SimConfig().to_dict()
    assert SimConfig(actions="4-connected").to_dict()["actions"] == "4-connected"


@pytest.mark.parametrize("tasks", ["delivery", "lifelong"])
def test_a_run_of_four_connected_robots_on_the_kiva_map(tasks):
    cfg = SimConfig(policy="karma", map="kiva", agents=60, ticks=60, seed=3, actions="4-connected",
                    tasks=tasks, make_way=True)
    grid = grid_for(cfg)
    r = simulate(cfg)
    assert r.violations == [] and r.stuck_at_end == 0 and r.metrics["Completed Tasks"] > 0
    first = {a.agent: a.heading for a in r.records[0].agents}
    for rec in r.records:
        assert all(a.heading == first[a.agent] for a in rec.agents)  # nobody ever turns
        assert not any(grid.cell(a.x, a.y) in grid.blocked for a in rec.agents)
    # moving without turning is faster than the paper's robots on the same world
    assert r.throughput > simulate(SimConfig(**{**cfg.to_dict(), "actions": "rotate"})).throughput


def test_karma_sim_runs_four_connected_robots_and_refuses_a_bad_model():
    ok = subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", "--actions", "4-connected", "--grid", "5",
                         "--agents", "6", "--ticks", "20", "--seeds", "1", "--jobs", "1"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert "4-connected moves" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", "--actions", "4-connected", "--streams",
                          "reference"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.processes
def test_four_connected_agents_over_zenoh_equal_the_simulator(tmp_path):
    from tests.test_processes import assert_same, processes

    cfg = SimConfig(policy="karma", map="kiva", agents=12, ticks=40, seed=6, actions="4-connected",
                    tasks="lifelong", make_way=True)
    run, records = processes(cfg, tmp_path, world="four")
    assert_same(run, records, cfg)


def test_pogema_runs_our_four_connected_plan_move_for_move():
    pytest.importorskip("pogema")
    from karma_dmapf.sim.pogema_host import run_in_pogema

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_in_pogema("kiva", agents=32, steps=64, policy="karma", seed=1, make_way=True,
                          actions="4-connected")
    assert r["steps"] == 64 and r["pogema_throughput"] == pytest.approx(r["goals"] / 64)
    assert r["goals"] - 32 <= r["fleet_goals"] <= r["goals"]
