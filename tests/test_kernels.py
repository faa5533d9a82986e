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

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.maps import parse, resolve
from karma_dmapf.engine.reservations import Table
from karma_dmapf.engine.search import bitset_kernels, compiled, distances, fast, kernels, limits, warm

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
        for module, name in ((kernels, "astar_phase"), (bitset_kernels, "layered")):
            real = getattr(module, name)

            def counted(*args, _real=real, _name=name):
                self.seen[_name] = self.seen.get(_name, 0) + 1
                return _real(*args)

            monkeypatch.setattr(module, name, counted)


@pytest.fixture
def compiled_on(monkeypatch):
    """The fast searches run compiled on every floor (use_compiled(True)) for the test, then as before."""
    monkeypatch.setattr(compiled, "_choice", True)


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
@pytest.mark.parametrize("floor", FLOORS)
def test_compiled_searches_return_the_python_routes(floor, actions, monkeypatch, compiled_on):
    grid = Grid(FLOORS[floor](), actions)
    rng = random.Random(zlib.crc32(f"{floor} {actions}".encode()))
    phases = Phases(monkeypatch)
    proofs = [0]  # searches the Python path proved hopeless (the compiled one must find none there)
    real_hopeless = fast.hopeless

    def hopeless(*args):
        found = real_hopeless(*args)
        proofs[0] += found
        return found

    monkeypatch.setattr(fast, "hopeless", hopeless)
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
        max_iterations = rng.choice([limits.MAX_ITERATIONS, 30, 60])
        route = fast.search_fast(grid, start, heading, goal, table, horizon, max_iterations)
        compiled.use_compiled(False)
        python = fast.search_fast(grid, start, heading, goal, table, horizon, max_iterations)
        compiled.use_compiled(True)
        assert route == python, f"search {i}: {start}->{goal} heading {heading} horizon {horizon}"
        outcomes["none" if python is None else "route"] += 1
    assert min(outcomes.values()) >= 10, outcomes
    assert phases.seen.get("layered", 0) >= 5 and proofs[0] >= 5, (phases.seen, proofs)


@pytest.mark.parametrize("layered_after", [limits.LAYERED_AFTER, 1])
@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_compiled_searches_honour_the_bans_of_strict_swaps(actions, layered_after, monkeypatch, compiled_on):
    """On the tables where the swap rule misses a swap with the avoided path (found by searching
    without bans), both compiled phases (the layered search alone at layered_after 1) give the
    Python's route with the bans, and it never swaps with that path."""
    from helpers import avoiding_case, avoiding_cases, swaps_with

    monkeypatch.setattr(limits, "LAYERED_AFTER", layered_after)
    holes = 0
    for args, hole in avoiding_cases(11, actions, [5, 6, 8], range(8, 16)):
        if not hole:
            continue
        holes += 1
        grid, table, path, start, heading, goal, horizon = avoiding_case(*args, strict=True)
        route = fast.search_fast(grid, start, heading, goal, table, horizon)
        compiled.use_compiled(False)
        python = fast.search_fast(grid, start, heading, goal, table, horizon)
        compiled.use_compiled(True)
        assert route == python
        assert route is None or not swaps_with(grid, start, heading, route, path)
        if holes == 8:
            break
    assert holes == 8


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_compiled_distance_tables_equal_the_breadth_first_search(actions):
    for floor in ("kiva", 9):
        grid = Grid(resolve(floor) if isinstance(floor, str) else floor, actions)
        ga = compiled.arrays(grid)
        for goal in random.Random(1).sample(grid.spawn_cells, 5):
            got = kernels.distances(ga.back_start, ga.back, goal, grid.cells * 4).tolist()
            assert got == distances._distances_to(grid, goal)


@pytest.mark.parametrize("actions", ["rotate", "4-connected"])
def test_compiled_point_distances_equal_the_python_search(actions):
    grid = Grid(resolve("kiva"), actions)
    ga = compiled.arrays(grid)
    rng = random.Random(2)
    free = [c for c in range(grid.cells) if c not in grid.blocked]
    for _ in range(200):
        a, b, h = rng.choice(free), rng.choice(free), rng.randrange(4)
        want = distances.point_distance(grid, a, h, b)
        assert kernels.point_distance(ga.fwd, ga.model, ga.n_stays, ga.xs, ga.ys, a, h, b) == want


def test_warming_reaches_every_kernel_in_both_action_models(monkeypatch):
    seen = set()
    # which model a call searched: layered's ``four``, else the stays per heading in the move table
    # (three for rotating robots, a wait alone for 4-connected ones)
    for module, name, four_of in ((kernels, "astar_phase", lambda a: a[5] == 1),
                                  (bitset_kernels, "layered", lambda a: bool(a[13])),
                                  (kernels, "point_distance", lambda a: a[2] == 1)):
        real = getattr(module, name)

        def spy(*args, _real=real, _name=name, _four=four_of):
            seen.add((_name, _four(args)))
            return _real(*args)

        monkeypatch.setattr(module, name, spy)
    monkeypatch.setattr(compiled, "_choice", None)
    assert warm.warm_kernels()
    assert compiled._choice is True  # and from then on the kernels run on every floor
    assert {("astar_phase", False), ("astar_phase", True), ("layered", False), ("layered", True),
            ("point_distance", False), ("point_distance", True)} <= seen


def test_a_run_without_the_kernels_is_the_same_run():
    """KARMA_DMAPF_JIT=0 (or no numba) falls back to the Python searches: the same records."""
    code = ("import json, sys, hashlib, msgspec; from karma_dmapf.engine.search import kernels;"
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


def test_small_floors_search_in_python_until_the_budget_and_large_ones_compiled_at_once(monkeypatch):
    monkeypatch.setattr(compiled, "_choice", None)
    monkeypatch.setattr(compiled, "_python_seconds", 0.0)
    small, large = Grid(10), Grid(resolve("kiva"))
    assert small.cells < compiled.LARGE_FLOOR <= large.cells
    assert compiled.kernels_for(small) is None and compiled.kernels_for(large) is kernels
    compiled.charge(compiled.PYTHON_BUDGET)
    assert compiled.kernels_for(small) is kernels
    compiled.use_compiled(False)
    assert compiled.kernels_for(small) is None and compiled.kernels_for(large) is None


def test_a_short_run_on_a_small_square_never_loads_numba_and_records_what_the_kernels_do():
    """The quick start: a fresh process's 10x10 run stays in Python (numba is not even imported),
    and records the run the compiled searches record."""
    code = ("import json, sys, hashlib, msgspec; from karma_dmapf.engine.search import use_compiled;"
            "from karma_dmapf.engine.config import SimConfig; from karma_dmapf.sim.run import simulate;"
            "use_compiled(None if sys.argv[1] == 'auto' else True);"
            "r = simulate(SimConfig(policy='karma', grid=10, agents=30, ticks=40, seed=3));"
            "print(json.dumps(['numba' in sys.modules, hashlib.sha256(msgspec.json.encode(r.records)).hexdigest()]))")
    out = {}
    for choice in ("auto", "on"):
        proc = subprocess.run([sys.executable, "-c", code, choice], capture_output=True, text=True, check=True)
        out[choice] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["auto"][0] is False and out["on"][0] is True
    assert out["auto"][1] == out["on"][1]
