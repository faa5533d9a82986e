"""Space-time A* for orientation-aware robots: reach the goal, then rest safely (MODEL.md §7).

A reservation table is a flat list ``occ`` with ``occ[t * G² + cell]`` = the id of the agent
on that cell at time t, or -1; its depth H is ``len(occ) // G² - 1``.

Two searches return the same kind of answer (an optimal route, or None):

* :func:`search_exact` reproduces the reference code's open list bit for bit: entries compare
  by (f, t) only, and among entries equal in both the binary heap's layout decides. That is what
  makes the reference rows reproducible digit for digit.
* :func:`search_fast` breaks (f, t) ties towards larger t (deeper first) and never pushes a
  state that cannot reach the goal within the horizon; it returns an equally optimal route
  after far fewer expansions. It is the default mode's planner.

Unobstructed "minimum time" searches are breadth-first distance tables (:func:`min_time`).
"""

from __future__ import annotations

import heapq
from array import array
from collections import OrderedDict, deque
from typing import TYPE_CHECKING

from karma_dmapf.engine.grid import STRIDE, Grid
from karma_dmapf.engine.reservations import Table
from karma_dmapf.engine.types import Action

if TYPE_CHECKING:
    import numpy as np

MAX_ITERATIONS = 100_000
#: Pops after which a search first asks whether it can succeed at all (see :func:`hopeless`).
PROOF_AFTER = 48
#: Pops after which a search settles the question exactly, layer by layer (see :func:`layered`).
LAYERED_AFTER = 64

_NAN = float("nan")


def _last_busy(occ: list[int], n_cells: int, cell: int, eff: int) -> int:
    """The last layer up to ``eff`` in which a cell is taken (-1: free throughout). A route may
    rest on the cell from any later time on: the reach-then-rest goal test."""
    for t in range(eff, -1, -1):
        if occ[t * n_cells + cell] != -1:
            return t
    return -1


def search_exact(
    grid: Grid,
    start: int,
    heading: int,
    goal: int,
    table: Table,
    horizon: int,
    max_iterations: int = MAX_ITERATIONS,
) -> list[int] | None:
    """Reference-exact A* over the reservation table ``occ`` (MODEL.md §7 and §19)."""
    if grid.four:
        raise ValueError("the exact search reproduces the paper's rotating robots; 4-connected moves use search_fast")
    n_cells = grid.cells
    occ = table.occ
    depth = table.depth
    if depth < 0:
        return None
    eff = min(horizon, depth)
    xs, ys, fwd = grid.xs, grid.ys, grid.fwd
    gx, gy = xs[goal], ys[goal]
    push, pop = heapq.heappush, heapq.heappop
    # Entries: (f * 4096 + t, a fresh NaN, cell, heading, t, goal_reached, parent). Two entries
    # with equal (f, t) differ at the NaN, and NaN < NaN is False both ways: exactly the
    # "not less in either direction" of the reference's state comparison.
    open_list = [((abs(xs[start] - gx) + abs(ys[start] - gy)) * 4096, _NAN + 0.0,
                  start, heading, 0, start == goal, None)]
    visited = set()
    last_busy: dict[int, int] = {}
    bans = table.bans or ()
    no_rest = grid.no_rest
    steps = 0
    while open_list:
        steps += 1
        if steps > max_iterations:
            return None
        if steps == PROOF_AFTER and hopeless(grid, start, goal, table, eff):
            return None
        if steps == LAYERED_AFTER and layered(grid, start, heading, goal, table, eff) is None:
            return None
        entry = pop(open_list)
        _, _, c, hd, t, gr, _ = entry
        key = (((t * n_cells + c) << 2) | hd) << 1 | gr
        if key in visited:
            continue
        visited.add(key)
        base = t * n_cells
        if occ[base + c] != -1:
            continue
        if gr and c not in no_rest:
            lb = last_busy.get(c)
            if lb is None:
                lb = last_busy[c] = _last_busy(occ, n_cells, c, eff)
            if lb < t:
                return _unwind_exact(grid, entry)
        nt = t + 1
        if nt > eff:
            continue
        nbase = base + n_cells
        hval = 0 if gr else abs(xs[c] - gx) + abs(ys[c] - gy)
        ngr = gr or c == goal
        if occ[nbase + c] == -1:
            k = (nt + hval) * 4096 + nt
            push(open_list, (k, _NAN + 0.0, c, hd, nt, ngr, entry))
            push(open_list, (k, _NAN + 0.0, c, (hd - 1) % 4, nt, ngr, entry))
            push(open_list, (k, _NAN + 0.0, c, (hd + 1) % 4, nt, ngr, entry))
        nc = fwd[c * 4 + hd]
        if nc >= 0 and occ[nbase + nc] == -1:
            a = occ[base + nc]
            if (a == -1 or a != occ[nbase + c]) and not (bans and ((base + c) << 2 | hd) in bans):
                hn = 0 if gr else abs(xs[nc] - gx) + abs(ys[nc] - gy)
                push(open_list, ((nt + hn) * 4096 + nt, _NAN + 0.0, nc, hd, nt,
                                 gr or nc == goal, entry))
    return None


def _unwind_exact(grid: Grid, entry: tuple) -> list[int]:
    cells, heads = [], []
    while entry is not None:
        cells.append(entry[2])
        heads.append(entry[3])
        entry = entry[6]
    cells.reverse()
    heads.reverse()
    return grid.route(cells, heads)


def search_fast(
    grid: Grid,
    start: int,
    heading: int,
    goal: int,
    table: Table,
    horizon: int,
    max_iterations: int = MAX_ITERATIONS,
) -> list[int] | None:
    """Optimal reach-then-rest A*: deep-first ties, integer states, parent pointers, and the
    exact unobstructed time-to-goal (turns included) as the heuristic instead of Manhattan."""
    n_cells = grid.cells
    occ = table.occ
    depth = table.depth
    if depth < 0:
        return None
    eff = min(horizon, depth)
    dist = _distance_entry(grid, goal)
    h0 = int(dist[start * 4 + heading])
    if h0 > eff:
        return None
    tt_span = eff + 2
    sbits = ((eff + 1) * n_cells * 8).bit_length()
    # State id: ((t * G² + cell) << 3) | heading << 1 | goal_reached.
    sid0 = (start << 3) | (heading << 1) | (start == goal)
    if occ[start] != -1:
        return None
    if not any(table.masks[: eff + 1]) and goal not in grid.no_rest:
        return _descend(grid, start, heading, goal, dist)
    kernels = _compiled()
    if kernels and sbits + ((eff + 1) * tt_span).bit_length() < 63:
        return _search_compiled(kernels, grid, start, heading, goal, table, eff, max_iterations, sid0, h0, sbits,
                                _as_array(kernels, dist))
    return _search_python(grid, goal, table, eff, max_iterations, _as_list(dist), tt_span, sbits, sid0, h0)


def _search_python(grid: Grid, goal: int, table: Table, eff: int, max_iterations: int, dist: list[int],
                   tt_span: int, sbits: int, sid0: int, h0: int) -> list[int] | None:
    """:func:`search_fast` after its preamble, in Python (the reference for :mod:`engine.kernels`)."""
    n_cells = grid.cells
    occ = table.occ
    fwd = grid.fwd
    smask = (1 << sbits) - 1
    start, heading = sid0 >> 3, (sid0 >> 1) & 3
    if grid.four:
        return _search_four(grid, goal, table, eff, max_iterations, dist, tt_span, sbits, sid0, h0)
    open_list = [((h0 * tt_span + tt_span - 1) << sbits) | sid0]
    # Every state is pushed once, by its first parent, and only onto free cells, so a popped
    # state needs neither a closed set nor a second occupancy check.
    parent = {sid0: -1}
    last_busy: dict[int, int] = {}
    bans = table.bans or ()
    no_rest = grid.no_rest
    push, pop = heapq.heappush, heapq.heappop
    steps = 0
    while open_list:
        steps += 1
        if steps > max_iterations:
            return None
        if steps == PROOF_AFTER and hopeless(grid, start, goal, table, eff):
            return None
        if steps == LAYERED_AFTER:
            # A long search: the layered search answers it outright with an optimal route.
            return layered(grid, start, heading, goal, table, eff)
        sid = pop(open_list) & smask
        q = sid >> 3
        t = q // n_cells
        c = q - t * n_cells
        hd = (sid >> 1) & 3
        gr = sid & 1
        if gr and c not in no_rest:
            lb = last_busy.get(c)
            if lb is None:
                lb = last_busy[c] = _last_busy(occ, n_cells, c, eff)
            if lb < t:
                return _unwind_fast(grid, sid, parent)
        nt = t + 1
        if nt > eff:
            continue
        nq = q + n_cells
        low = tt_span - 1 - nt
        c4 = c * 4
        if occ[nq] == -1:
            # wait, turn left, turn right: same cell, next layer
            if gr or c == goal:
                sb = (nq << 3) | 1
                kb = (nt * tt_span + low) << sbits
                for nh in (hd, (hd - 1) & 3, (hd + 1) & 3):
                    s = sb | (nh << 1)
                    if s not in parent:
                        parent[s] = sid
                        push(open_list, kb | s)
            else:
                sb = nq << 3
                for nh in (hd, (hd - 1) & 3, (hd + 1) & 3):
                    f = nt + dist[c4 + nh]
                    if f <= eff:
                        s = sb | (nh << 1)
                        if s not in parent:
                            parent[s] = sid
                            push(open_list, ((f * tt_span + low) << sbits) | s)
        nc = fwd[c4 + hd]
        if nc >= 0:
            ni = nq - c + nc
            if occ[ni] == -1:
                a = occ[q - c + nc]
                if (a == -1 or a != occ[nq]) and not (bans and (q << 2 | hd) in bans):
                    if gr or nc == goal:
                        s = (ni << 3) | (hd << 1) | 1
                        f = nt
                    else:
                        s = (ni << 3) | (hd << 1)
                        f = nt + dist[nc * 4 + hd]
                    if f <= eff and s not in parent:
                        parent[s] = sid
                        push(open_list, ((f * tt_span + low) << sbits) | s)
    return None


#: engine.kernels once loaded (numba imported), False while the searches stay in Python, None
#: before the first search asks (see :func:`use_compiled`).
_kernels = None


def use_compiled(on: bool) -> None:
    """Whether :func:`search_fast` may run in the compiled kernels (the default where one process
    plans for a fleet) or stays in Python (an agent process planning for one robot, where numba
    would cost ~170 MB and 0.7 s to start); the routes are the same either way."""
    global _kernels
    _kernels = None if on else False


def _compiled():
    """engine.kernels if the searches may use it (imported on the first question), else False."""
    global _kernels
    if _kernels is None:
        try:
            from karma_dmapf.engine import kernels
        except ImportError:  # pragma: no cover - numba is a dependency
            _kernels = False
        else:
            _kernels = kernels if kernels.AVAILABLE else False
    return _kernels


class _GridArrays:
    """A floor's tables as the kernels take them: forward and backward moves, the reverse-move
    lists (CSR) of the distance tables, and the bitsets of :func:`_consts` in 64-bit words."""

    __slots__ = ("fwd", "bwd", "xs", "ys", "back_start", "back", "words", "full", "moves", "restable", "no_rest")

    def __init__(self, grid: Grid) -> None:
        import numpy as np

        self.fwd = np.array(grid.fwd, np.int32)
        self.bwd = np.array(grid.bwd, np.int32)
        self.xs, self.ys = np.array(grid.xs, np.int64), np.array(grid.ys, np.int64)
        back = _back(grid)
        self.back_start = np.cumsum([0] + [len(b) for b in back], dtype=np.int64)
        self.back = np.array([p for b in back for p in b], np.int32)
        self.words = (grid.cells + 63) // 64
        full, moves, restable = _consts(grid)
        self.full = _words([full], self.words)[0]
        self.restable = _words([restable], self.words)[0]
        self.no_rest = np.zeros(grid.cells, np.uint8)
        self.no_rest[sorted(grid.no_rest)] = 1
        self.moves = _words(list(moves), self.words)


_ARRAYS: dict[str, _GridArrays] = {}


def _arrays(grid: Grid) -> _GridArrays:
    ga = _ARRAYS.get(grid.key)
    if ga is None:
        ga = _ARRAYS[grid.key] = _GridArrays(grid)
    return ga


def _words(ints: list[int], words: int) -> np.ndarray:
    """Big-int bitsets as rows of 64-bit words, least significant word first."""
    import numpy as np

    raw = b"".join(x.to_bytes(words * 8, "little") for x in ints)
    return np.frombuffer(raw, "<u8").astype(np.uint64, copy=False).reshape(len(ints), words)


class _Scratch:
    """The compiled A* phase's buffers, reused by every search of this process: its open list,
    its first-parent hash (a power of two, at most a third full), the route it writes."""

    def __init__(self, depth: int) -> None:
        import numpy as np

        pushes = 1 + 5 * LAYERED_AFTER  # at most five successors per pop before the hand-over
        self.heap = np.empty(pushes, np.int64)
        self.keys = np.empty(1 << (3 * pushes).bit_length(), np.int64)
        self.vals = np.empty(self.keys.size, np.int64)
        self.cells = np.empty(depth + 1, np.int32)
        self.heads = np.empty(depth + 1, np.int32)
        self.no_bans = np.empty(0, np.int64)  # what a table without bans hands the kernels


_SCRATCH: list[_Scratch] = []
assert array("i").itemsize == 4, "reservation tables are read by the kernels as 32-bit ints"


def _search_compiled(kernels, grid: Grid, start: int, heading: int, goal: int, table: Table, eff: int,
                     max_iterations: int, sid0: int, h0: int, sbits: int, dist: np.ndarray) -> list[int] | None:
    """:func:`_search_python` in :mod:`engine.kernels` (the same route)."""
    ga = _arrays(grid)
    if not _SCRATCH or _SCRATCH[0].cells.size <= eff:
        _SCRATCH[:] = [_Scratch(eff)]
    sc = _SCRATCH[0]
    occ = kernels.np.frombuffer(table.occ, kernels.np.int32)
    n_cells, four = grid.cells, grid.four
    # No proof of hopelessness at PROOF_AFTER pops: it only ever answers "no route", which the
    # layered search, exact, answers as well; compiled, the layered search costs less than the
    # proof it would spare (the same answers, 10 % more ticks/s on the warehouse maps).
    bans = kernels.np.array(sorted(table.bans), kernels.np.int64) if table.bans else sc.no_bans
    k = kernels.astar_phase(occ, n_cells, eff, ga.fwd, dist, sid0, h0, goal, four, max_iterations, LAYERED_AFTER,
                            sbits, bans, ga.no_rest, sc.heap, sc.keys, sc.vals, sc.cells, sc.heads)
    if k == kernels.GO_LAYERED:
        masks = _words(table.masks[: eff + 1], ga.words)
        k = kernels.layered(masks, occ, ga.fwd, ga.bwd, n_cells, ga.full, ga.restable, ga.moves, grid.height,
                            start, heading, goal, eff, four, bans, sc.cells, sc.heads)
    if k < 0:
        return None
    return grid.route(sc.cells[:k].tolist(), sc.heads[:k].tolist())


#: Searches of :func:`warm_kernels` per action model: enough to reach every kernel (a test checks).
WARM_SEARCHES = 30


def warm_kernels() -> bool:
    """Compile (or load from numba's disk cache) every kernel the searches use, by searching a
    small crowded floor in both action models: a process that plans against a clock (an agent
    in a negotiation) calls this before it joins, and a launcher before it starts a fleet, so
    that its agents load the cache instead of each compiling it. Whether kernels are in use."""
    kernels = _compiled()
    if not kernels:
        return False
    with kernels.compile_lock():
        _warm(kernels)
    return True


def _warm(kernels) -> None:
    import random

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
        ga = _arrays(grid)  # min_time's kernel, which a cached distance table would bypass
        kernels.point_distance(ga.fwd, ga.xs, ga.ys, free[0], 0, free[-1], grid.four)


def _search_four(grid: Grid, goal: int, table: Table, eff: int, max_iterations: int, dist: list[int],
                 tt_span: int, sbits: int, sid0: int, h0: int) -> list[int] | None:
    """:func:`search_fast` for 4-connected robots, from its start state ``sid0`` (the same state
    ids and keys): a wait or a move to any of four neighbours, the heading never changing (so
    one heading bit pattern throughout, and no turns)."""
    n_cells = grid.cells
    occ = table.occ
    fwd = grid.fwd
    smask = (1 << sbits) - 1
    start, heading = sid0 >> 3, (sid0 >> 1) & 3
    hbits = heading << 1
    open_list = [((h0 * tt_span + tt_span - 1) << sbits) | sid0]
    parent = {sid0: -1}
    last_busy: dict[int, int] = {}
    bans = table.bans or ()
    no_rest = grid.no_rest
    push, pop = heapq.heappush, heapq.heappop
    steps = 0
    while open_list:
        steps += 1
        if steps > max_iterations:
            return None
        if steps == PROOF_AFTER and hopeless(grid, start, goal, table, eff):
            return None
        if steps == LAYERED_AFTER:
            return layered(grid, start, heading, goal, table, eff)
        sid = pop(open_list) & smask
        q = sid >> 3
        t = q // n_cells
        c = q - t * n_cells
        gr = sid & 1
        if gr and c not in no_rest:
            lb = last_busy.get(c)
            if lb is None:
                lb = last_busy[c] = _last_busy(occ, n_cells, c, eff)
            if lb < t:
                return _unwind_fast(grid, sid, parent)
        nt = t + 1
        if nt > eff:
            continue
        nq = q + n_cells
        low = tt_span - 1 - nt
        here_next = occ[nq]
        if here_next == -1:  # wait
            if gr or c == goal:
                s, f = (nq << 3) | hbits | 1, nt
            else:
                s, f = (nq << 3) | hbits, nt + dist[c * 4 + heading]
            if f <= eff and s not in parent:
                parent[s] = sid
                push(open_list, ((f * tt_span + low) << sbits) | s)
        for m in range(4):
            nc = fwd[c * 4 + m]
            if nc < 0:
                continue
            ni = nq - c + nc
            if occ[ni] != -1:
                continue
            a = occ[q - c + nc]
            if a != -1 and a == here_next:
                continue  # a swap with the robot coming the other way
            if bans and (q << 2 | m) in bans:
                continue
            if gr or nc == goal:
                s, f = (ni << 3) | hbits | 1, nt
            else:
                s, f = (ni << 3) | hbits, nt + dist[nc * 4 + heading]
            if f <= eff and s not in parent:
                parent[s] = sid
                push(open_list, ((f * tt_span + low) << sbits) | s)
    return None


def _descend(grid: Grid, start: int, heading: int, goal: int, dist: list[int]) -> list[int]:
    """An optimal route on an empty table: follow the distance table down to the goal."""
    route = []
    c, h = start, heading
    fwd = grid.fwd
    if grid.four:
        while c != goal:
            d = dist[c * 4 + h]
            m = next(m for m in range(4) if fwd[c * 4 + m] >= 0 and dist[fwd[c * 4 + m] * 4 + h] == d - 1)
            route.append(Action.MOVE_N + m)
            c = fwd[c * 4 + m]
        return route
    while c != goal:
        d = dist[c * 4 + h]
        nc = fwd[c * 4 + h]
        if nc >= 0 and dist[nc * 4 + h] == d - 1:
            route.append(Action.FORWARD)
            c = nc
        elif dist[c * 4 + (h - 1) % 4] == d - 1:
            route.append(Action.LEFT)
            h = (h - 1) % 4
        else:
            route.append(Action.RIGHT)
            h = (h + 1) % 4
    return route


def _unwind_fast(grid: Grid, sid: int, parent: dict[int, int]) -> list[int]:
    n_cells = grid.cells
    cells, heads = [], []
    while sid != -1:
        cells.append((sid >> 3) % n_cells)
        heads.append((sid >> 1) & 3)
        sid = parent[sid]
    cells.reverse()
    heads.reverse()
    return grid.route(cells, heads)


_MASKS: dict[str, tuple[int, tuple[int, int, int, int], int]] = {}


def hopeless(grid: Grid, start: int, goal: int, table: Table, eff: int) -> bool:
    """Whether no route can exist: reachability in a relaxation of the search (any allowed
    direction, no turning, no swap rule) over the table's bitmasks, a few big-int ops per layer. Only a
    proof of failure is acted on, so exact searches stay exact."""
    masks = table.masks
    n = grid.height
    full, (m0, m1, m2, m3), restable = _consts(grid)
    free, rest = _free_layers(full, masks, eff, restable)
    sbit, gbit = 1 << start, 1 << goal
    if not free[0] & sbit:
        return True
    if start == goal:
        ng, gr = 0, sbit
    else:
        ng, gr = sbit, 0
    for t in range(eff + 1):
        if gr & rest[t]:
            return False
        if t == eff:
            break
        f = free[t + 1]
        e_ng = (ng | ((ng & m1) << n) | ((ng & m3) >> n) | ((ng & m0) << 1) | ((ng & m2) >> 1)) & f
        e_gr = (gr | ((gr & m1) << n) | ((gr & m3) >> n) | ((gr & m0) << 1) | ((gr & m2) >> 1)) & f
        gr = e_gr | (e_ng & gbit)
        ng = e_ng & ~gbit
        if not (ng or gr):
            return True
    return True


def _free_layers(full: int, masks: list[int], eff: int, restable: int) -> tuple[list[int], list[int]]:
    """Per layer up to ``eff``: the free cells, and the cells a route may rest on from then on
    (free through ``eff``, and among ``restable``: not a junction of the lanes)."""
    free = [full & ~masks[t] for t in range(eff + 1)]
    rest = [0] * (eff + 1)
    acc = restable
    for t in range(eff, -1, -1):
        acc &= free[t]
        rest[t] = acc
    return free, rest


def _swap_rows(grid: Grid, table: Table, t: int, frontier: int) -> tuple[int, int, int, int]:
    """Per heading, the cells from which a forward move from t to t + 1 is allowed on the floor
    (:func:`_consts`) and swaps with no one. A search state stands on a cell free at t, so only the
    cells taken at t + 1 and free at t (the arrivals) can be swap-blocked: the one whose
    arriving agent came from the cell ahead. Only bits at the search's states of layer t
    (``frontier``) are ever read, so only arrivals there need their mover looked up."""
    moves = _consts(grid)[1]
    masks, occ, n = table.masks, table.occ, grid.cells
    m = masks[t + 1] & ~masks[t] & frontier
    blk = [0, 0, 0, 0]
    if table.bans:
        for code in table.bans:
            if code // (4 * n) == t:
                blk[code & 3] |= 1 << ((code >> 2) - t * n)
    if not m and not table.bans:
        return moves
    nbrs = _neighbours(grid)
    base0, base1 = t * n, (t + 1) * n
    while m:
        low = m & -m
        c = low.bit_length() - 1
        m ^= low
        aid = occ[base1 + c]
        for h, nc in nbrs[c]:
            if occ[base0 + nc] == aid:
                blk[h] |= low
                break
    return moves[0] & ~blk[0], moves[1] & ~blk[1], moves[2] & ~blk[2], moves[3] & ~blk[3]


def layered(grid: Grid, start: int, heading: int, goal: int, table: Table, eff: int) -> list[int] | None:
    """The same search done breadth-first over time with bitsets: per layer and heading, the
    set of reachable cells, before and after the goal was reached. Exact (turns, waits, the
    swap rule, reach-then-rest); returns an optimal route, or None when none exists."""
    if grid.four:
        return _layered_four(grid, start, heading, goal, table, eff)
    size = grid.height
    full, _, restable = _consts(grid)
    free, rest = _free_layers(full, table.masks, eff, restable)
    sbit, gbit = 1 << start, 1 << goal
    if not free[0] & sbit:
        return None
    rows: dict[int, tuple] = {}  # the swap rows of each layer the search reached
    # Reachable cells per heading: a* before the goal was reached, b* after (the goal reached).
    a0 = a1 = a2 = a3 = b0 = b1 = b2 = b3 = 0
    if start == goal:
        b0, b1, b2, b3 = (sbit if h == heading else 0 for h in range(4))
    else:
        a0, a1, a2, a3 = (sbit if h == heading else 0 for h in range(4))
    not_goal = ~gbit
    layers = []
    for t in range(eff + 1):
        layers.append((a0, a1, a2, a3, b0, b1, b2, b3))
        if (b0 | b1 | b2 | b3) & rest[t]:
            return _walk_back(grid, goal, layers, rest, rows)
        if t == eff:
            break
        f = free[t + 1]
        k0, k1, k2, k3 = rows[t] = _swap_rows(grid, table, t, a0 | a1 | a2 | a3 | b0 | b1 | b2 | b3)
        n0 = (a0 | a1 | a3 | ((a0 & k0) << 1)) & f
        n1 = (a1 | a2 | a0 | (((a1 & k1) << size) & full)) & f
        n2 = (a2 | a3 | a1 | ((a2 & k2) >> 1)) & f
        n3 = (a3 | a0 | a2 | ((a3 & k3) >> size)) & f
        if b0 | b1 | b2 | b3:
            b0, b1, b2, b3 = ((b0 | b1 | b3 | ((b0 & k0) << 1)) & f,
                              (b1 | b2 | b0 | (((b1 & k1) << size) & full)) & f,
                              (b2 | b3 | b1 | ((b2 & k2) >> 1)) & f,
                              (b3 | b0 | b2 | ((b3 & k3) >> size)) & f)
        if (n0 | n1 | n2 | n3) & gbit:
            b0 |= n0 & gbit
            b1 |= n1 & gbit
            b2 |= n2 & gbit
            b3 |= n3 & gbit
            n0 &= not_goal
            n1 &= not_goal
            n2 &= not_goal
            n3 &= not_goal
        a0, a1, a2, a3 = n0, n1, n2, n3
        if not (a0 | a1 | a2 | a3 | b0 | b1 | b2 | b3):
            break
    return None


def _walk_back(grid: Grid, goal: int, layers: list[tuple], rest: list[int], rows: dict[int, tuple]) -> list[int]:
    """The route of :func:`layered`: from a resting goal-reached state of the last layer back to
    the start, one layer at a time (a wait or a turn on the same cell, else a forward move)."""
    t = len(layers) - 1
    g = 1
    h = next(h for h in range(4) if layers[t][4 + h] & rest[t])
    m = layers[t][4 + h] & rest[t]
    c = (m & -m).bit_length() - 1
    cells, heads = [c], [h]
    while t > 0:
        prev = layers[t - 1]
        back = _behind(grid, c, h)
        step = None
        for pg in ((1, 0) if c == goal else (g,)):
            for ph in (h, (h + 1) & 3, (h - 1) & 3):  # wait, or the turn that ends in h
                if prev[pg * 4 + ph] >> c & 1:
                    step = (pg, ph, c)
                    break
            if step is None and back >= 0 and prev[pg * 4 + h] >> back & 1 and rows[t - 1][h] >> back & 1:
                step = (pg, h, back)
            if step is not None:
                break
        g, h, c = step
        cells.append(c)
        heads.append(h)
        t -= 1
    cells.reverse()
    heads.reverse()
    return grid.route(cells, heads)


def _layered_four(grid: Grid, start: int, heading: int, goal: int, table: Table, eff: int) -> list[int] | None:
    """:func:`layered` for 4-connected robots: one reachable set per layer (before and after
    the goal), a move along any of the four directions, the heading never changing."""
    size = grid.height
    full, _, restable = _consts(grid)
    free, rest = _free_layers(full, table.masks, eff, restable)
    sbit, gbit = 1 << start, 1 << goal
    if not free[0] & sbit:
        return None
    rows: dict[int, tuple] = {}
    a, b = (0, sbit) if start == goal else (sbit, 0)
    layers = []
    for t in range(eff + 1):
        layers.append((a, b))
        if b & rest[t]:
            return _walk_back_four(grid, heading, goal, layers, rest, rows)
        if t == eff:
            break
        f = free[t + 1]
        k0, k1, k2, k3 = rows[t] = _swap_rows(grid, table, t, a | b)
        n = (a | ((a & k0) << 1) | (((a & k1) << size) & full) | ((a & k2) >> 1) | ((a & k3) >> size)) & f
        if b:
            b = (b | ((b & k0) << 1) | (((b & k1) << size) & full) | ((b & k2) >> 1) | ((b & k3) >> size)) & f
        b |= n & gbit
        a = n & ~gbit
        if not (a | b):
            break
    return None


def _walk_back_four(grid: Grid, heading: int, goal: int, layers: list[tuple], rest: list[int],
                    rows: dict[int, tuple]) -> list[int]:
    """The route of :func:`_layered_four`, walked back from a resting state of the last layer."""
    t = len(layers) - 1
    g = 1
    m = layers[t][1] & rest[t]
    c = (m & -m).bit_length() - 1
    cells = [c]
    while t > 0:
        prev = layers[t - 1]
        step = None
        for pg in ((1, 0) if c == goal else (g,)):
            if prev[pg] >> c & 1:
                step = (pg, c)
                break
            for d in range(4):
                back = _behind(grid, c, d)
                if back >= 0 and prev[pg] >> back & 1 and rows[t - 1][d] >> back & 1:
                    step = (pg, back)
                    break
            if step is not None:
                break
        g, c = step
        cells.append(c)
        t -= 1
    cells.reverse()
    return grid.route(cells, [heading] * len(cells))


def _behind(grid: Grid, cell: int, heading: int) -> int:
    """The cell from which a forward move along ``heading`` ends on ``cell`` (-1: none)."""
    return grid.bwd[cell * 4 + heading]


def _consts(grid: Grid) -> tuple[int, tuple[int, int, int, int], int]:
    # ``full`` is the floor's free cells, so that every layer's free set leaves out obstacles;
    # ``moves[h]`` the cells from which a move along h is allowed (stays on the floor, enters no
    # obstacle, follows the lanes), so that a shifted set never wraps round a column's end;
    # ``restable`` the free cells a route may end on (all but the lanes' junctions).
    consts = _MASKS.get(grid.key)
    if consts is None:
        blocked, fwd = grid.blocked, grid.fwd
        full = sum(1 << c for c in range(grid.cells) if c not in blocked)
        moves = tuple(sum(1 << c for c in range(grid.cells) if fwd[c * 4 + h] >= 0) for h in range(4))
        restable = full & ~sum(1 << c for c in grid.no_rest)
        consts = _MASKS[grid.key] = (full, moves, restable)
    return consts


_NEIGHBOURS: dict[str, list[tuple[tuple[int, int], ...]]] = {}


def _neighbours(grid: Grid) -> list[tuple[tuple[int, int], ...]]:
    """Per cell, the (heading, cell ahead) pairs that stay on the grid."""
    nb = _NEIGHBOURS.get(grid.key)
    if nb is None:
        fwd = grid.fwd
        nb = _NEIGHBOURS[grid.key] = [tuple((h, fwd[c * 4 + h]) for h in range(4) if fwd[c * 4 + h] >= 0)
                                       for c in range(grid.cells)]
    return nb


#: Distance tables by (floor, goal cell), least recently used first, bounded in bytes so that a
#: map with thousands of stations does not hold a table for each one. With the kernels a table
#: is an int32 array only (4 bytes a state: 160 KB on the MovingAI warehouse, which a thousand
#: robots' goals fill 1 000 of); the Python searches index a list faster (and a large distance is
#: an object of its own there, ~36 bytes a state).
_DIST_CACHE: OrderedDict[tuple[str, int], list[int] | np.ndarray] = OrderedDict()
_DIST_BUDGET = 512 * 2**20
_dist_bytes = 0
_BACK: dict[str, list[list[int]]] = {}


def _table_bytes(dist: list[int] | np.ndarray) -> int:
    return 36 * len(dist) if isinstance(dist, list) else dist.nbytes


def _distance_entry(grid: Grid, goal: int) -> list[int] | np.ndarray:
    """A goal's distance table: an array with the kernels, else a list (both index alike)."""
    global _dist_bytes
    key = (grid.key, goal)
    dist = _DIST_CACHE.get(key)
    if dist is None:
        kernels = _compiled()
        if kernels:
            ga = _arrays(grid)
            dist = kernels.distances(ga.back_start, ga.back, goal, grid.cells * 4)
        else:
            dist = _distances_to(grid, goal)
        _DIST_CACHE[key] = dist
        _dist_bytes += _table_bytes(dist)
        while _dist_bytes > _DIST_BUDGET and len(_DIST_CACHE) > 1:
            _dist_bytes -= _table_bytes(_DIST_CACHE.popitem(last=False)[1])
    else:
        _DIST_CACHE.move_to_end(key)
    return dist


def _as_list(dist: list[int] | np.ndarray) -> list[int]:
    # an array the kernels built, read by a Python search (too large for the kernels, or after use_compiled(False))
    return dist if isinstance(dist, list) else dist.tolist()


def _as_array(kernels, dist: list[int] | np.ndarray) -> np.ndarray:
    return kernels.np.array(dist, kernels.np.int32) if isinstance(dist, list) else dist


def distances_to_goal(grid: Grid, goal: int) -> list[int] | np.ndarray:
    """Actions from every state (cell * 4 + heading) to ``goal`` unobstructed (-1: never); shared, read only."""
    return _distance_entry(grid, goal)


def min_time(grid: Grid, start: int, heading: int, goal: int) -> int:
    """Actions of the unobstructed time-optimal route from a pose to a cell (uncounted; -1: none).

    From the goal's distance table if one is at hand, else by a point-to-point search: the
    coordinator and the agents ask this of every robot's goal and of every new task, and on a
    large map with hundreds of robots building (and caching) a whole table for each such
    question evicted the tables the searches need, at 15 ms a table on the MovingAI warehouse."""
    dist = _DIST_CACHE.get((grid.key, goal))
    if dist is not None:
        return int(dist[start * 4 + heading])
    kernels = _compiled()
    if kernels and grid.cells * 4 < 1 << 21:
        ga = _arrays(grid)
        return int(kernels.point_distance(ga.fwd, ga.xs, ga.ys, start, heading, goal, grid.four))
    return _point_distance(grid, start, heading, goal)


def _point_distance(grid: Grid, start: int, heading: int, goal: int) -> int:
    # A* over (cell, heading) with the Manhattan distance, admissible for both action models
    # (every action moves at most one cell): the same number as the distance table's.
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
    back = _back(grid)
    while queue:
        s = queue.popleft()
        d = dist[s] + 1
        for p in back[s]:
            if dist[p] < 0:
                dist[p] = d
                queue.append(p)
    return dist


def _back(grid: Grid) -> list[list[int]]:
    """Per state, the states one action leads from into it (the reverse moves)."""
    back = _BACK.get(grid.key)
    if back is None:
        n = grid.cells
        back = [[] for _ in range(n * 4)]
        succ = grid.succ
        for s in range(n * 4):
            for a in grid.actions:
                nxt = succ[s * STRIDE + a]
                if nxt != s:
                    back[nxt].append(s)
        _BACK[grid.key] = back
    return back
