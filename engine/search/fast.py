"""The default mode's space-time A*: reach the goal, then rest safely (MODEL.md §7), optimal and fast.

It breaks (f, t) ties towards larger t (deeper first), uses the exact unobstructed time-to-goal
(turns included) as its heuristic instead of the Manhattan distance, and never pushes a state that
cannot reach the goal within the horizon; it returns a route as short as the reference search's
after far fewer expansions. Long searches hand over to the layered search (:mod:`.bitsets`); on
floors where it repays (:mod:`.compiled`) the whole search runs in the kernels.
"""

from __future__ import annotations

import heapq
from time import perf_counter

import karma_dmapf.engine.search.compiled as compiled
import karma_dmapf.engine.search.limits as limits
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Table
from karma_dmapf.engine.search.bitsets import hopeless, layered
from karma_dmapf.engine.search.distances import as_list, distance_entry
from karma_dmapf.engine.search.tables import ahead, last_busy, stays, steps


def search_fast(
    grid: Grid,
    start: int,
    heading: int,
    goal: int,
    table: Table,
    horizon: int,
    max_iterations: int = limits.MAX_ITERATIONS,
) -> list[int] | None:
    """Optimal reach-then-rest A*: deep-first ties, integer states, parent pointers, and the
    exact unobstructed time-to-goal (turns included) as the heuristic instead of Manhattan."""
    n_cells = grid.cells
    occ = table.occ
    depth = table.depth
    if depth < 0:
        return None
    eff = min(horizon, depth)
    kernels = compiled.kernels_for(grid)
    dist = distance_entry(grid, goal, kernels)
    h0 = int(dist[start * 4 + heading])
    if not 0 <= h0 <= eff:  # -1: the goal is out of reach on this floor (where the descent would never end)
        return None
    tt_span = eff + 2
    sbits = ((eff + 1) * n_cells * 8).bit_length()
    # State id: ((t * G² + cell) << 3) | heading << 1 | goal_reached.
    sid0 = (start << 3) | (heading << 1) | (start == goal)
    if occ[start] != -1:
        return None
    if not any(table.masks[: eff + 1]) and goal not in grid.no_rest:
        return _descend(grid, start, heading, goal, dist)
    if kernels and sbits + ((eff + 1) * tt_span).bit_length() < 63:
        if isinstance(dist, list):
            dist = kernels.np.array(dist, kernels.np.int32)
        return compiled.search(kernels, grid, start, heading, goal, table, eff, max_iterations, sid0, h0, sbits,
                               dist)
    t0 = perf_counter()
    route = _search_python(grid, goal, table, eff, max_iterations, as_list(dist), tt_span, sbits, sid0, h0)
    compiled.charge(perf_counter() - t0)
    return route


def _search_python(grid: Grid, goal: int, table: Table, eff: int, max_iterations: int, dist: list[int],
                   tt_span: int, sbits: int, sid0: int, h0: int) -> list[int] | None:
    """:func:`search_fast` after its preamble, in Python (the reference for :mod:`.kernels`), one
    loop for every action model, driven by its move table (:mod:`.tables`). Against the hand-written
    loop per model it replaced, on searches recorded from runs (5x5, 10x10, 15x15, kiva, kiva
    4-connected): from 6 % faster to 4.5 % slower, the machine's noise."""
    n_cells = grid.cells
    occ = table.occ
    turns, moves = stays(grid), ahead(grid)
    smask = (1 << sbits) - 1
    start, heading = sid0 >> 3, (sid0 >> 1) & 3
    open_list = [((h0 * tt_span + tt_span - 1) << sbits) | sid0]
    # Every state is pushed once, by its first parent, and only onto free cells, so a popped
    # state needs neither a closed set nor a second occupancy check.
    parent = {sid0: -1}
    busy: dict[int, int] = {}
    bans = table.bans or ()
    no_rest = grid.no_rest
    push, pop = heapq.heappush, heapq.heappop
    proof_after, layered_after = limits.PROOF_AFTER, limits.LAYERED_AFTER
    steps = 0
    while open_list:
        steps += 1
        if steps > max_iterations:
            return None
        if steps == proof_after and hopeless(grid, start, goal, table, eff):
            return None
        if steps == layered_after:
            # A long search: the layered search answers it outright with an optimal route.
            return layered(grid, start, heading, goal, table, eff)
        sid = pop(open_list) & smask
        q = sid >> 3
        t = q // n_cells
        c = q - t * n_cells
        hd = (sid >> 1) & 3
        gr = sid & 1
        if gr and c not in no_rest:
            lb = busy.get(c)
            if lb is None:
                lb = busy[c] = last_busy(occ, n_cells, c, eff)
            if lb < t:
                return _unwind_fast(grid, sid, parent)
        nt = t + 1
        if nt > eff:
            continue
        nq = q + n_cells
        low = tt_span - 1 - nt
        c4 = c * 4
        here_next = occ[nq]
        if here_next == -1:
            # the stays (a wait, the turns): same cell, next layer
            if gr or c == goal:
                sb = (nq << 3) | 1
                kb = (nt * tt_span + low) << sbits
                for nh in turns[hd]:
                    s = sb | (nh << 1)
                    if s not in parent:
                        parent[s] = sid
                        push(open_list, kb | s)
            else:
                sb = nq << 3
                for nh in turns[hd]:
                    f = nt + dist[c4 + nh]
                    if f <= eff:
                        s = sb | (nh << 1)
                        if s not in parent:
                            parent[s] = sid
                            push(open_list, ((f * tt_span + low) << sbits) | s)
        hbits = hd << 1
        for nc, d in moves[c4 + hd]:
            ni = nq - c + nc
            if occ[ni] != -1:
                continue
            a = occ[q - c + nc]
            if a != -1 and a == here_next:
                continue  # a swap with the robot coming the other way
            if bans and (q << 2 | d) in bans:
                continue
            if gr or nc == goal:
                s, f = (ni << 3) | hbits | 1, nt
            else:
                s, f = (ni << 3) | hbits, nt + dist[nc * 4 + hd]
            if f <= eff and s not in parent:
                parent[s] = sid
                push(open_list, ((f * tt_span + low) << sbits) | s)
    return None


def _descend(grid: Grid, start: int, heading: int, goal: int, dist: list[int]) -> list[int]:
    """An optimal route on an empty table: follow the distance table down to the goal (the first
    move, else the first turn, in the model's order, that gets a step closer)."""
    turns, moves = steps(grid)
    fwd = grid.fwd
    route = []
    c, h = start, heading
    while c != goal:
        d = dist[c * 4 + h] - 1
        for m, a in moves[h]:
            nc = fwd[c * 4 + m]
            if nc >= 0 and dist[nc * 4 + h] == d:
                route.append(a)
                c = nc
                break
        else:
            for nh, a in turns[h]:
                if dist[c * 4 + nh] == d:
                    route.append(a)
                    h = nh
                    break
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
