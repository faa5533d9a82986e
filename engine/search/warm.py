"""Loading the kernels up front: a process that plans against a clock, or a launcher before its fleet."""

from __future__ import annotations

import random

import karma_dmapf.engine.search.compiled as compiled
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Table
from karma_dmapf.engine.search.fast import search_fast

#: Searches of :func:`warm_kernels` per action model: enough to reach every kernel (a test checks).
WARM_SEARCHES = 30


def warm_kernels() -> bool:
    """Compile (or load from numba's disk cache) every kernel the searches use, by searching a
    small crowded floor in both action models, and use them from now on, on every floor: a
    process that plans against a clock (an agent in a negotiation) calls this before it joins, a
    launcher before it starts a fleet (so that its agents load the cache instead of each compiling
    it), a pool's worker before its runs. Whether kernels are in use (not after use_compiled(False))."""
    if compiled._choice is False:
        return False
    kernels = compiled.load()
    if not kernels:
        return False
    compiled.use_compiled(True)
    with kernels.compile_lock():
        _warm(kernels)
    return True


def _warm(kernels) -> None:
    rng = random.Random(0)
    for actions in ("rotate", "4-connected"):
        grid = Grid(12, actions)
        free = [c for c in range(grid.cells) if c not in grid.blocked]
        for aid in range(WARM_SEARCHES):
            table = Table.empty(grid.cells, 24)
            for other in range(aid % 40 + 10):
                path = [rng.choice(free)]
                for _ in range(rng.randrange(24)):
                    path.append(rng.choice([path[-1], *(n for n in grid.fwd[path[-1] * 4:path[-1] * 4 + 4] if n >= 0)]))
                table.write_path(path, other, only_free=True)
            search_fast(grid, rng.choice(free), rng.randrange(4), rng.choice(free), table, 24)
        ga = compiled.arrays(grid)  # min_time's kernel, which a cached distance table would bypass
        kernels.point_distance(ga.fwd, ga.model, ga.n_stays, ga.xs, ga.ys, free[0], 0, free[-1])
