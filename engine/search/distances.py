"""Unobstructed distances: per goal a table of actions from every pose (the fast search's
heuristic, the waypoints' guide), and the minimum times of MODEL.md §5 (uncounted searches)."""

from __future__ import annotations

import heapq
from collections import OrderedDict, deque
from typing import TYPE_CHECKING

from karma_dmapf.engine.grid import STRIDE, Grid
from karma_dmapf.engine.search.compiled import arrays, kernels_for
from karma_dmapf.engine.search.tables import back

if TYPE_CHECKING:
    import numpy as np

#: Distance tables by (floor, goal cell), least recently used first, bounded in bytes so that a
#: map with thousands of stations does not hold a table for each one. With the kernels a table
#: is an int32 array only (4 bytes a state: 160 KB on the MovingAI warehouse, which a thousand
#: robots' goals fill 1 000 of); the Python searches index a list faster (and a large distance is
#: an object of its own there, ~36 bytes a state).
_DIST_CACHE: OrderedDict[tuple[str, int], list[int] | np.ndarray] = OrderedDict()
_DIST_BUDGET = 512 * 2**20
_dist_bytes = 0


def _table_bytes(dist: list[int] | np.ndarray) -> int:
    return 36 * len(dist) if isinstance(dist, list) else dist.nbytes


def distance_entry(grid: Grid, goal: int, kernels) -> list[int] | np.ndarray:
    """A goal's distance table: an array where the floor's searches run compiled (``kernels``,
    :func:`.compiled.kernels_for`), else a list (both index alike)."""
    global _dist_bytes
    key = (grid.key, goal)
    dist = _DIST_CACHE.get(key)
    if dist is None:
        if kernels:
            ga = arrays(grid)
            dist = kernels.distances(ga.back_start, ga.back, goal, grid.cells * 4)
        else:
            dist = _distances_to(grid, goal)
        _DIST_CACHE[key] = dist
        _dist_bytes += _table_bytes(dist)
        while _dist_bytes > _DIST_BUDGET and len(_DIST_CACHE) > 1:
            _dist_bytes -= _table_bytes(_DIST_CACHE.popitem(last=False)[1])
    else:
        _DIST_CACHE.move_to_end(key)
        if kernels and isinstance(dist, list):
            # a table from before the process loaded the kernels: once an array, for good
            _dist_bytes -= _table_bytes(dist)
            dist = _DIST_CACHE[key] = kernels.np.array(dist, kernels.np.int32)
            _dist_bytes += _table_bytes(dist)
    return dist


def as_list(dist: list[int] | np.ndarray) -> list[int]:
    """A distance table as a Python search reads it fastest."""
    # an array the kernels built, read by a Python search (too large for the kernels, or after use_compiled(False))
    return dist if isinstance(dist, list) else dist.tolist()


def distances_to_goal(grid: Grid, goal: int) -> list[int] | np.ndarray:
    """Actions from every state (cell * 4 + heading) to ``goal`` unobstructed (-1: never); shared, read only."""
    return distance_entry(grid, goal, kernels_for(grid))


def min_time(grid: Grid, start: int, heading: int, goal: int) -> int:
    """Actions of the unobstructed time-optimal route from a pose to a cell (uncounted; -1: none).

    From the goal's distance table if one is at hand, else by a point-to-point search: the
    coordinator and the agents ask this of every robot's goal and of every new task, and on a
    large map with hundreds of robots building (and caching) a whole table for each such
    question evicted the tables the searches need, at 15 ms a table on the MovingAI warehouse."""
    dist = _DIST_CACHE.get((grid.key, goal))
    if dist is not None:
        return int(dist[start * 4 + heading])
    kernels = kernels_for(grid)
    if kernels and grid.cells * 4 < 1 << 21:
        ga = arrays(grid)
        return int(kernels.point_distance(ga.fwd, ga.model, ga.n_stays, ga.xs, ga.ys, start, heading, goal))
    return point_distance(grid, start, heading, goal)


def point_distance(grid: Grid, start: int, heading: int, goal: int) -> int:
    """:func:`min_time` by A* over (cell, heading) in Python, without a distance table."""
    # The Manhattan distance is admissible for both action models (every action moves at most
    # one cell): the same number as the distance table's.
    if start == goal:
        return 0
    xs, ys, succ, actions = grid.xs, grid.ys, grid.succ, grid.actions
    gx, gy = xs[goal], ys[goal]
    s0 = start * 4 + heading
    best = {s0: 0}
    open_list = [(abs(xs[start] - gx) + abs(ys[start] - gy), 0, s0)]
    pop, push = heapq.heappop, heapq.heappush
    while open_list:
        _, g, s = pop(open_list)
        if g > best[s]:
            continue
        if s >> 2 == goal:
            return g
        ng = g + 1
        for a in actions:
            n = succ[s * STRIDE + a]
            if n != s and ng < best.get(n, ng + 1):
                best[n] = ng
                c = n >> 2
                push(open_list, (ng + abs(xs[c] - gx) + abs(ys[c] - gy), ng, n))
    return -1


def _distances_to(grid: Grid, goal: int) -> list[int]:
    # Reverse breadth-first search over (cell, heading): a pose reaches the goal cell in d
    # steps if one of its successors does in d - 1.
    n = grid.cells
    dist = [-1] * (n * 4)
    queue = deque()
    for h in range(4):
        dist[goal * 4 + h] = 0
        queue.append(goal * 4 + h)
    rev = back(grid)
    while queue:
        s = queue.popleft()
        d = dist[s] + 1
        for p in rev[s]:
            if dist[p] < 0:
                dist[p] = d
                queue.append(p)
    return dist
