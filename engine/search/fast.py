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
from karma_dmapf.engine.search.tables import last_busy
from karma_dmapf.engine.types import Action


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
    dist = distance_entry(grid, goal)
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
    if kernels and sbits + ((eff + 1) * tt_span).bit_length() < 63:
        if isinstance(dist, list):
            dist = kernels.np.array(dist, kernels.np.int32)
        return compiled.search(kernels, grid, start, heading, goal, table, eff, max_iterations, sid0, h0, sbits,
                               dist)
    t0 = perf_counter()
    search = _search_four if grid.four else _search_rotate
    route = search(grid, goal, table, eff, max_iterations, as_list(dist), tt_span, sbits, sid0, h0)
    compiled.charge(perf_counter() - t0)
    return route


def _search_rotate(grid: Grid, goal: int, table: Table, eff: int, max_iterations: int, dist: list[int],
                   tt_span: int, sbits: int, sid0: int, h0: int) -> list[int] | None:
    """:func:`search_fast` after its preamble for rotating robots, in Python (the reference for
    :mod:`.kernels`)."""
    n_cells = grid.cells
    occ = table.occ
    fwd = grid.fwd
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
            return layered(grid, start, heading, goal, table, eff)
        sid = pop(open_list) & smask
        q = sid >> 3
        t = q // n_cells
        c = q - t * n_cells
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
