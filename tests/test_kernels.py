"""The compiled search kernels give the Python search's answers, route for route, on every map
shape (one word of cells and many; columns shorter and longer than a word), in both action
models, through every phase (the A* phase, the layered search; and the Python's proof of hopelessness,
which the compiled path leaves to the layered search, gives no other answer)."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

from karma_dmapf.engine import astar, kernels
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.maps import parse, resolve
from karma_dmapf.engine.reservations import Table

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")
ROOT = Path(__file__).resolve().parent.parent


def tall_map(width: int, height: int, seed: int) -> str:
    """A MovingAI map taller than a 64-bit word, with scattered obstacles."""
    rng = random.Random(seed)
    rows = ["".join("@" if rng.random() < 0.12 else "." for _ in range(width)) for _ in range(height)]
    return f"type octile\nheight {height}\nwidth {width}\nmap\n" + "\n".join(rows) + "\n"


FLOORS = {
    "square 7": lambda: 7,
    "square 12": lambda: 12,
    "kiva": lambda: resolve("kiva"),
    "tall 5x70": lambda: parse(tall_map(5, 70, 3), "tall"),
}


def crowded(grid: Grid, depth: int, rng: random.Random, robots: int) -> Table:
    """A table of random walks (some written over others, as the negotiation does; some into
    free cells only, their missed swaps banned or not, as a bidder writes the planner's path)."""
    table = Table.empty(grid.cells, depth)
    free = [c for c in range(grid.cells) if c not in grid.blocked]
    for aid in range(robots):
        path = [rng.choice(free)]
        for _ in range(rng.randrange(depth + 2)):
            c = path[-1]
            path.append(rng.choice([c, *(n for n in grid.fwd[c * 4:c * 4 + 4] if n >= 0)]))
        only_free = rng.random() < 0.5
        table.write_path(path, aid, only_free=only_free)
        if only_free and rng.random() < 0.3:
            table.forbid_swaps(grid, path)
    return table


class Phases:
    """Counts which kernels a search reached (so that no test passes on the easy phase alone)."""

    def __init__(self, monkeypatch) -> None:
        self.seen: dict[str, int] = {}
        for name in ("astar_phase", "layered"):
            real = getattr(kernels, name)

            def counted(*args, _real=real, _name=name):
                self.seen[_name] = self.seen.get(_name, 0) + 1
                return _real(*args)

            monkeypatch.setattr(kernels, name, counted)


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
@pytest.mark.parametrize("floor", FLOORS)
def test_compiled_searches_return_the_python_routes(floor, actions, monkeypatch):
    monkeypatch.setattr(astar, "_kernels", kernels)
    grid = Grid(FLOORS[floor](), actions)
    rng = random.Random(zlib.crc32(f"{floor} {actions}".encode()))
    phases = Phases(monkeypatch)
    proofs = [0]  # searches the Python path proved hopeless (the compiled one must find none there)
    real_hopeless = astar.hopeless

    def hopeless(*args):
        found = real_hopeless(*args)
        proofs[0] += found
        return found

    monkeypatch.setattr(astar, "hopeless", hopeless)
    free = [c for c in range(grid.cells) if c not in grid.blocked]
    depth = 16 if grid.cells < 200 else 30
    outcomes = {"route": 0, "none": 0}
    # searches until every phase and outcome was met often enough (random tables rarely need the
    # layered search), within a bound
    for i in range(3000):
        if min(outcomes.values()) >= 10 and phases.seen.get("layered", 0) >= 5 and proofs[0] >= 5:
            break
        table = crowded(grid, depth, rng, rng.randrange(len(free) // 30, len(free) // 3))
        start, goal, heading = rng.choice(free), rng.choice(free), rng.randrange(4)
        horizon = rng.choice([depth, depth - 4, depth + 3])
        max_iterations = rng.choice([astar.MAX_ITERATIONS, 30, 60])
        compiled = astar.search_fast(grid, start, heading, goal, table, horizon, max_iterations)
        astar.use_compiled(False)
        python = astar.search_fast(grid, start, heading, goal, table, horizon, max_iterations)
        astar.use_compiled(True)
        assert compiled == python, f"search {i}: {start}->{goal} heading {heading} horizon {horizon}"
        outcomes["none" if python is None else "route"] += 1
    assert min(outcomes.values()) >= 10, outcomes
    assert phases.seen.get("layered", 0) >= 5 and proofs[0] >= 5, (phases.seen, proofs)


@pytest.mark.parametrize("layered_after", [astar.LAYERED_AFTER, 1])
@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_compiled_searches_honour_the_bans_of_strict_swaps(actions, layered_after, monkeypatch):
    """On the tables where the swap rule misses a swap with the avoided path (found by searching
    without bans), both compiled phases (the layered search alone at layered_after 1) give the
    Python's route with the bans, and it never swaps with that path."""
    from helpers import avoiding_case, avoiding_cases, swaps_with

    monkeypatch.setattr(astar, "_kernels", kernels)
    monkeypatch.setattr(astar, "LAYERED_AFTER", layered_after)
    holes = 0
    for args, hole in avoiding_cases(11, actions, [5, 6, 8], range(8, 16)):
        if not hole:
            continue
        holes += 1
        grid, table, path, start, heading, goal, horizon = avoiding_case(*args, strict=True)
        compiled = astar.search_fast(grid, start, heading, goal, table, horizon)
        astar.use_compiled(False)
        python = astar.search_fast(grid, start, heading, goal, table, horizon)
        astar.use_compiled(True)
        assert compiled == python
        assert compiled is None or not swaps_with(grid, start, heading, compiled, path)
        if holes == 8:
            break
    assert holes == 8


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_compiled_distance_tables_equal_the_breadth_first_search(actions):
    for floor in ("kiva", 9):
        grid = Grid(resolve(floor) if isinstance(floor, str) else floor, actions)
        ga = astar._arrays(grid)
        for goal in random.Random(1).sample(grid.spawn_cells, 5):
            got = kernels.distances(ga.back_start, ga.back, goal, grid.cells * 4).tolist()
            assert got == astar._distances_to(grid, goal)


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_compiled_point_distances_equal_the_python_search(actions):
    grid = Grid(resolve("kiva"), actions)
    ga = astar._arrays(grid)
    rng = random.Random(2)
    free = [c for c in range(grid.cells) if c not in grid.blocked]
    for _ in range(200):
        a, b, h = rng.choice(free), rng.choice(free), rng.randrange(4)
        assert kernels.point_distance(ga.fwd, ga.xs, ga.ys, a, h, b, grid.four) == astar._point_distance(grid, a, h, b)


def test_warming_reaches_every_kernel_in_both_action_models(monkeypatch):
    seen = set()
    for name, four_at in (("astar_phase", 8), ("layered", 13), ("point_distance", 6)):
        real = getattr(kernels, name)

        def spy(*args, _real=real, _name=name, _at=four_at):
            seen.add((_name, None if _at is None else bool(args[_at])))
            return _real(*args)

        monkeypatch.setattr(kernels, name, spy)
    monkeypatch.setattr(astar, "_kernels", kernels)
    assert astar.warm_kernels()
    assert {("astar_phase", False), ("astar_phase", True), ("layered", False), ("layered", True),
            ("point_distance", False), ("point_distance", True)} <= seen


def test_a_run_without_the_kernels_is_the_same_run():
    """KARMA_DMAPF_JIT=0 (or no numba) falls back to the Python searches: the same records."""
    code = ("import json, sys, hashlib, msgspec; from karma_dmapf.engine import kernels;"
            "from karma_dmapf.engine.config import SimConfig; from karma_dmapf.sim.run import simulate;"
            "r = simulate(SimConfig(policy='karma', map='kiva', agents=30, ticks=30, seed=3, make_way=True));"
            "print(json.dumps([kernels.AVAILABLE, hashlib.sha256(msgspec.json.encode(r.records)).hexdigest()]))")
    out = {}
    for jit in ("1", "0"):
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                              env={**os.environ, "KARMA_DMAPF_JIT": jit})
        out[jit] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["1"][0] is True and out["0"][0] is False
    assert out["1"][1] == out["0"][1]
