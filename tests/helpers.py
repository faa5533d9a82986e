"""Small builders shared by the tests."""

from __future__ import annotations

import heapq
import random

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Table

DIRS = [(0, 1), (1, 0), (0, -1), (-1, 0)]


def table_from(grid: Grid, layers: list[dict[tuple[int, int], int]]) -> Table:
    """A table from per-layer {(x, y): id} maps."""
    table = Table.empty(grid.cells, len(layers) - 1)
    for t, layer in enumerate(layers):
        for (x, y), aid in layer.items():
            c = grid.cell(x, y)
            table.occ[t * grid.cells + c] = aid
            table.masks[t] |= 1 << c
    return table


def banned(grid: Grid, table: Table, t: int, cell: int, to: int) -> bool:
    """Whether the table bans the move from ``cell`` at t to ``to`` at t + 1 (Table.forbid_swaps)."""
    d = next(d for d in range(4) if grid.fwd[cell * 4 + d] == to)
    return bool(table.bans) and ((t * grid.cells + cell) * 4 + d) in table.bans


def swaps_with(grid: Grid, start: int, heading: int, route, path) -> bool:
    """Whether a route swaps cells with ``path`` (both from t = 0, the path held at its end)."""
    cells = grid.replay(start, heading, route)[0]
    at = lambda t: path[min(t, len(path) - 1)]  # noqa: E731
    return any(cells[t] != cells[t - 1] and cells[t - 1] == at(t) and cells[t] == at(t - 1)
               for t in range(1, len(cells)))


def assert_valid_route(grid: Grid, table: Table, start: int, heading: int, goal: int, route, horizon: int):
    """A search's answer obeys the model: its action codes, free cells, no swap, a safe rest off the lanes'
    junctions, the goal on the way; a 4-connected robot never turns."""
    assert all(a in grid.codes for a in route)
    cells, heads = grid.replay(start, heading, route)
    if grid.four:
        assert set(heads) == {heading}
    n = grid.cells
    for t in range(1, len(cells)):
        assert cells[t] not in grid.blocked and table.occ[t * n + cells[t]] == -1
        assert grid.manhattan(cells[t], cells[t - 1]) <= 1
        a, b = table.occ[(t - 1) * n + cells[t]], table.occ[t * n + cells[t - 1]]
        assert not (cells[t] != cells[t - 1] and a != -1 and a == b), "swap"
        if cells[t] != cells[t - 1]:
            assert not banned(grid, table, t - 1, cells[t - 1], cells[t]), "a banned move"
    eff = min(horizon, table.depth)
    assert all(table.occ[t * n + cells[-1]] == -1 for t in range(len(cells) - 1, eff + 1)), "unsafe rest"
    assert cells[-1] not in grid.no_rest, "a rest on a junction"
    assert goal in cells


def exhaustive_length(grid: Grid, start: int, heading: int, goal: int, table: Table, horizon: int):
    """Shortest reach-then-rest route length by breadth-first search over time (or None); no
    route rests on a junction of the lanes."""
    n, occ = grid.cells, table.occ
    eff = min(horizon, table.depth)

    def free(t, c):
        return occ[t * n + c] == -1

    def rests(t, c):
        return c not in grid.no_rest and all(free(tt, c) for tt in range(t, eff + 1))

    if not free(0, start):
        return None
    layer = {(start, heading, start == goal)}
    for t in range(eff + 1):
        if any(gr and rests(t, c) for c, _, gr in layer):
            return t
        if t == eff:
            return None
        nxt = set()
        for c, h, gr in layer:
            if free(t + 1, c):
                for nh in ((h,) if grid.four else (h, (h - 1) % 4, (h + 1) % 4)):
                    nxt.add((c, nh, gr or c == goal))
            # a rotating robot moves along its heading, a 4-connected one along any direction
            for d in (range(4) if grid.four else (h,)):
                nc = grid.fwd[c * 4 + d]
                if nc >= 0 and free(t + 1, nc):
                    a, b = occ[t * n + nc], occ[(t + 1) * n + c]
                    if not (a != -1 and a == b) and not banned(grid, table, t, c, nc):
                        nxt.add((nc, h, gr or nc == goal))
        layer = nxt
    return None


class _State:
    __slots__ = ("x", "y", "th", "t", "gr")

    def __init__(self, x, y, th, t, gr):
        self.x, self.y, self.th, self.t, self.gr = x, y, th, t, gr

    def __lt__(self, other):
        return self.t < other.t


def literal_reference_astar(grid: Grid, start: int, heading: int, goal: int, table: Table, horizon: int):
    """A line-by-line transcription of MODEL.md §7 with (f, state, path) heap entries."""
    n, occ = grid.cells, table.occ
    size = grid.size
    eff = min(horizon, table.depth)
    gx, gy = grid.xy(goal)

    def R(t, x, y):
        return occ[t * n + x * size + y]

    def man(x, y):
        return abs(x - gx) + abs(y - gy)

    sx, sy = grid.xy(start)
    open_list = [(man(sx, sy), _State(sx, sy, heading, 0, (sx, sy) == (gx, gy)), [])]
    visited = set()
    steps = 0
    while open_list:
        steps += 1
        if steps > 100_000:
            return None
        _, s, path = heapq.heappop(open_list)
        key = (s.x, s.y, s.th, s.t, s.gr)
        if key in visited:
            continue
        visited.add(key)
        new_path = path + [s]
        if R(s.t, s.x, s.y) != -1:
            continue
        if s.gr and all(R(t, s.x, s.y) == -1 for t in range(s.t, eff + 1)):
            return [(p.x * size + p.y, p.th) for p in new_path]
        nt = s.t + 1
        if nt > eff:
            continue
        h = 0 if s.gr else man(s.x, s.y)
        g2 = s.gr or (s.x, s.y) == (gx, gy)
        if R(nt, s.x, s.y) == -1:
            for th in (s.th, (s.th - 1) % 4, (s.th + 1) % 4):
                heapq.heappush(open_list, (nt + h, _State(s.x, s.y, th, nt, g2), new_path))
        dx, dy = DIRS[s.th]
        nx, ny = s.x + dx, s.y + dy
        if 0 <= nx < size and 0 <= ny < size and R(nt, nx, ny) == -1:
            a, b = R(s.t, nx, ny), R(nt, s.x, s.y)
            if not (a != -1 and b != -1 and a == b):
                hn = 0 if s.gr else man(nx, ny)
                heapq.heappush(open_list, (nt + hn, _State(nx, ny, s.th, nt, s.gr or (nx, ny) == (gx, gy)),
                                           new_path))
    return None


def random_table(rng: random.Random, grid: Grid, depth: int, walkers: int):
    """A table of random walkers (diagonal steps too; the first walker at a (t, cell) keeps it)."""
    layers = [dict() for _ in range(depth + 1)]
    for aid in range(1, walkers + 1):
        x, y = rng.randrange(grid.size), rng.randrange(grid.size)
        for t in range(depth + 1):
            if rng.random() < 0.4:
                nx, ny = x + rng.choice((-1, 0, 1)), y + rng.choice((-1, 0, 1))
                if grid.in_bounds(nx, ny):
                    x, y = nx, ny
            layers[t].setdefault((x, y), aid)
    return table_from(grid, layers)


def avoiding_case(seed: int, size: int, depth: int, walkers: int, actions: str, strict: bool):
    """A crowded case with one more path written into the free cells only, as a bidder writes the
    planner's path it must avoid (MODEL.md §10.2), its missed swaps banned if ``strict``."""
    rng = random.Random(seed)
    grid = Grid(size, actions)
    table = random_table(rng, grid, depth, walkers)
    path = [rng.randrange(grid.cells)]
    for _ in range(depth):
        c = path[-1]
        path.append(rng.choice([c, *(n for n in grid.fwd[c * 4:c * 4 + 4] if n >= 0)]))
    table.write_path(path, 99, only_free=True)
    if strict:
        table.forbid_swaps(grid, path)
    start, goal = rng.randrange(grid.cells), rng.randrange(grid.cells)
    return grid, table, path, start, rng.randrange(4), goal, depth


def avoiding_cases(seed: int, actions: str, sizes: list[int], depths: range, tries: int = 20000):
    """Up to ``tries`` random :func:`avoiding_case` arguments, each with whether the search on the
    paper's table (no bans) swaps with the avoided path: a swap its swap rule let through."""
    from karma_dmapf.engine.search import search_fast

    rng = random.Random(seed)
    for _ in range(tries):
        args = (rng.randrange(10**9), rng.choice(sizes), rng.randrange(depths.start, depths.stop),
                rng.randrange(3, 9), actions)
        grid, table, path, start, heading, goal, horizon = avoiding_case(*args, strict=False)
        route = search_fast(grid, start, heading, goal, table, horizon)
        yield args, route is not None and swaps_with(grid, start, heading, route, path)
