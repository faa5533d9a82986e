"""The reference mode's space-time A*: the reference code's open list, bit for bit (MODEL.md §7, §19).

Entries compare by (f, t) only, and among entries equal in both the binary heap's layout
decides; that is what makes the reference rows reproducible digit for digit. Rotating robots
only, in Python only (:mod:`heapq`'s layout is the specification).

A reservation table is a flat list ``occ`` with ``occ[t * G² + cell]`` = the id of the agent on
that cell at time t, or -1; its depth H is ``len(occ) // G² - 1``.
"""

from __future__ import annotations

import heapq

import karma_dmapf.engine.search.limits as limits
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Table
from karma_dmapf.engine.search.bitsets import hopeless, layered
from karma_dmapf.engine.search.tables import last_busy

_NAN = float("nan")


def search_exact(
    grid: Grid,
    start: int,
    heading: int,
    goal: int,
    table: Table,
    horizon: int,
    max_iterations: int = limits.MAX_ITERATIONS,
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
    busy: dict[int, int] = {}
    bans = table.bans or ()
    no_rest = grid.no_rest
    proof_after, layered_after = limits.PROOF_AFTER, limits.LAYERED_AFTER
    steps = 0
    while open_list:
        steps += 1
        if steps > max_iterations:
            return None
        if steps == proof_after and hopeless(grid, start, goal, table, eff):
            return None
        if steps == layered_after and layered(grid, start, heading, goal, table, eff) is None:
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
            lb = busy.get(c)
            if lb is None:
                lb = busy[c] = last_busy(occ, n_cells, c, eff)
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
