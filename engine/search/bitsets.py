"""The layered search: the fast search done breadth-first over time with bitsets (bit = cell), per
layer the set of reachable states, and a relaxation of it that proves a search hopeless.

Python big ints here; :mod:`.bitset_kernels` holds the same sets in 64-bit words. A search hands
over to these after :data:`.limits.PROOF_AFTER` and :data:`.limits.LAYERED_AFTER` pops.

The layered search keeps a hand-written loop per action model (:func:`layered`,
:func:`_layered_four`), unlike the A* loop: driven by the move table instead, one loop over the
reachable sets took 20 to 43 % longer on searches recorded from runs, the whole Python fast search
(which hands a few of them over) 5 to 10 % longer.
"""

from __future__ import annotations

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Table
from karma_dmapf.engine.search.tables import behind, consts, neighbours


def hopeless(grid: Grid, start: int, goal: int, table: Table, eff: int) -> bool:
    """Whether no route can exist: reachability in a relaxation of the search (any allowed
    direction, no turning, no swap rule) over the table's bitmasks, a few big-int ops per layer. Only a
    proof of failure is acted on, so exact searches stay exact."""
    masks = table.masks
    n = grid.height
    full, (m0, m1, m2, m3), restable = consts(grid)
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
    moves = consts(grid)[1]
    masks, occ, n = table.masks, table.occ, grid.cells
    m = masks[t + 1] & ~masks[t] & frontier
    blk = [0, 0, 0, 0]
    if table.bans:
        for code in table.bans:
            if code // (4 * n) == t:
                blk[code & 3] |= 1 << ((code >> 2) - t * n)
    if not m and not table.bans:
        return moves
    nbrs = neighbours(grid)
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
    full, _, restable = consts(grid)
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
        back = behind(grid, c, h)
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
    full, _, restable = consts(grid)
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
                back = behind(grid, c, d)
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
