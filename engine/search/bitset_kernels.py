"""Compiled layered search (numba): :func:`~.bitsets.layered` and its walk back, in both action models.

The same sets as the Python's big ints, held in 64-bit words; see :mod:`.kernels` for how the
kernels are loaded and cached.

Unlike the A* phase, the layer step keeps a hand-written form per action model (``_advance``,
``_advance_four``): driven by the move table instead (per set, the sets its stays come from and
the directions of its moves), it took 3 to 10 % longer on searches recorded from runs (10x10,
15x15, kiva 4-connected, the one-way warehouse, every search handed over at once), the whole
compiled search 3 to 7 % longer.
"""

from __future__ import annotations

import numpy as np

from karma_dmapf.engine.search.kernels import NO_ROUTE, jit

_U1 = np.uint64(1)
_ZERO = np.uint64(0)


# --------------------------------------------------------------------------- bitsets in words
# A set of cells is an array of 64-bit words (cell c is bit c & 63 of word c >> 6). The searches
# spread from one start cell by at most one cell a layer, so every loop runs over the words
# lo..hi the sets can have reached, widened by ``_reach`` words a layer; every buffer is zero
# outside the words written so far, and the range only grows.
@jit
def _reach(size):
    """Words a set can spread into in one layer (a move of ``size`` bits, across a column)."""
    return (size >> 6) + 1


@jit
def _shl(src, k, out, lo, hi):
    """out = src << k over words lo..hi (src is zero outside them)."""
    q, r = k >> 6, np.uint64(k & 63)
    for i in range(hi, lo - 1, -1):
        j = i - q
        v = _ZERO
        if j >= 0:
            v = src[j] << r
            if r != _ZERO and j > 0:
                v |= src[j - 1] >> (np.uint64(64) - r)
        out[i] = v


@jit
def _shr(src, k, out, lo, hi):
    """out = src >> k over words lo..hi."""
    w = src.size
    q, r = k >> 6, np.uint64(k & 63)
    for i in range(lo, hi + 1):
        j = i + q
        v = _ZERO
        if j < w:
            v = src[j] >> r
            if r != _ZERO and j + 1 < w:
                v |= src[j + 1] << (np.uint64(64) - r)
        out[i] = v


@jit
def _any(x, lo, hi):
    for i in range(lo, hi + 1):
        if x[i] != _ZERO:
            return True
    return False


@jit
def _meets(x, y, lo, hi):
    for i in range(lo, hi + 1):
        if x[i] & y[i] != _ZERO:
            return True
    return False


@jit
def _bit(x, c, lo, hi):
    """Bit ``c`` of a set whose words lo..hi are the only ones written."""
    i = c >> 6
    return lo <= i <= hi and (x[i] >> np.uint64(c & 63)) & _U1 != _ZERO


@jit
def _lowest(x, lo, hi):
    for i in range(lo, hi + 1):
        v = x[i]
        if v != _ZERO:
            b = 0
            while (v >> np.uint64(b)) & _U1 == _ZERO:
                b += 1
            return i * 64 + b
    return -1


@jit
def _free_layers(masks, full, restable, eff):
    w = full.size
    free = np.empty((eff + 1, w), np.uint64)
    rest = np.empty((eff + 1, w), np.uint64)
    for t in range(eff + 1):
        for i in range(w):
            free[t, i] = full[i] & ~masks[t, i]
    acc = restable.copy()
    for t in range(eff, -1, -1):
        for i in range(w):
            acc[i] &= free[t, i]
            rest[t, i] = acc[i]
    return free, rest


@jit
def _shifted(x, h, size, full, out, lo, hi):
    """out = x moved one cell along heading h (N: +1 bit, E: +size, S: -1, W: -size)."""
    if h == 0:
        _shl(x, 1, out, lo, hi)
    elif h == 1:
        _shl(x, size, out, lo, hi)
        for i in range(lo, hi + 1):
            out[i] &= full[i]
    elif h == 2:
        _shr(x, 1, out, lo, hi)
    else:
        _shr(x, size, out, lo, hi)


@jit
def _swap_rows(masks, occ, fwd, n_cells, moves, t, frontier, bans, rows, lo, hi):
    """:func:`.bitsets._swap_rows` into ``rows[0..3]``, over words lo..hi."""
    for h in range(4):
        for i in range(lo, hi + 1):
            rows[h, i] = moves[h, i]
    for b in bans:
        if b // (4 * n_cells) == t:
            c = (b >> 2) - t * n_cells
            rows[b & 3, c >> 6] &= ~(_U1 << np.uint64(c & 63))
    base0, base1 = t * n_cells, (t + 1) * n_cells
    for i in range(lo, hi + 1):
        m = masks[t + 1, i] & ~masks[t, i] & frontier[i]
        while m != _ZERO:
            b = 0
            while (m >> np.uint64(b)) & _U1 == _ZERO:
                b += 1
            bit = _U1 << np.uint64(b)
            m &= ~bit
            c = i * 64 + b
            aid = occ[base1 + c]
            for h in range(4):
                nc = fwd[c * 4 + h]
                if nc >= 0 and occ[base0 + nc] == aid:
                    rows[h, i] &= ~bit
                    break


@jit
def _advance(x, k, f, full, size, tmp, tmp2, out, lo, hi):
    """One layer of the rotating robots' reachable sets: per heading, wait or turn into it, or
    move forward along it where the swap rows ``k`` allow (:func:`.bitsets.layered`)."""
    for h in range(4):
        for i in range(lo, hi + 1):
            tmp[i] = x[h, i] & k[h, i]
        _shifted(tmp, h, size, full, tmp2, lo, hi)
        left, right = (h + 1) & 3, (h - 1) & 3
        for i in range(lo, hi + 1):
            out[h, i] = (x[h, i] | x[left, i] | x[right, i] | tmp2[i]) & f[i]


@jit
def _advance_four(x, k, f, full, size, tmp, tmp2, out, lo, hi):
    """One layer of a 4-connected robot's reachable set (:func:`.bitsets.layered`)."""
    for i in range(lo, hi + 1):
        out[i] = x[i]
    for h in range(4):
        for i in range(lo, hi + 1):
            tmp[i] = x[i] & k[h, i]
        _shifted(tmp, h, size, full, tmp2, lo, hi)
        for i in range(lo, hi + 1):
            out[i] |= tmp2[i]
    for i in range(lo, hi + 1):
        out[i] &= f[i]


@jit
def layered(masks, occ, fwd, bwd, n_cells, full, restable, moves, size, start, heading, goal, eff, four, bans,
            out_cells, out_heads):
    """:func:`.bitsets.layered` (and its 4-connected form) with its walk back: the route's
    length in states (written to ``out_*``) or NO_ROUTE."""
    w = full.size
    free, rest = _free_layers(masks, full, restable, eff)
    lo = hi = start >> 6
    if not _bit(free[0], start, lo, hi):
        return NO_ROUTE
    sets = 1 if four else 4
    # layers[t, g * sets + h]: reachable cells at t with heading h, before (g = 0) and after
    # (g = 1) the goal was reached; 4-connected robots keep one heading (h = 0 here). Only the
    # words spans[t] of layer t are written.
    layers = np.empty((eff + 1, 2 * sets, w), np.uint64)
    spans = np.empty((eff + 1, 2), np.int64)
    rows = np.empty((eff + 1, 4, w), np.uint64)  # read only where a layer's set has a bit
    cur = np.zeros((2 * sets, w), np.uint64)
    nxt = np.zeros((2 * sets, w), np.uint64)
    tmp = np.zeros(w, np.uint64)
    tmp2 = np.zeros(w, np.uint64)
    frontier = np.zeros(w, np.uint64)
    gw, gb = goal >> 6, _U1 << np.uint64(goal & 63)
    h0 = 0 if four else heading
    cur[(sets if start == goal else 0) + h0, lo] = _U1 << np.uint64(start & 63)
    d = _reach(size)
    for t in range(eff + 1):
        layers[t, :, lo:hi + 1] = cur[:, lo:hi + 1]
        spans[t, 0], spans[t, 1] = lo, hi
        for h in range(sets):
            if _meets(cur[sets + h], rest[t], lo, hi):
                return _walk_back(layers, spans, rest, rows, bwd, goal, heading, t, four, out_cells, out_heads)
        if t == eff:
            break
        for i in range(lo, hi + 1):
            v = _ZERO
            for j in range(2 * sets):
                v |= cur[j, i]
            frontier[i] = v
        lo, hi = max(0, lo - d), min(w - 1, hi + d)
        _swap_rows(masks, occ, fwd, n_cells, moves, t, frontier, bans, rows[t], lo, hi)
        f = free[t + 1]
        reached = False
        for h in range(sets):
            if _any(cur[sets + h], lo, hi):
                reached = True
        if four:
            _advance_four(cur[0], rows[t], f, full, size, tmp, tmp2, nxt[0], lo, hi)
            if reached:
                _advance_four(cur[1], rows[t], f, full, size, tmp, tmp2, nxt[1], lo, hi)
        else:
            _advance(cur[0:4], rows[t], f, full, size, tmp, tmp2, nxt[0:4], lo, hi)
            if reached:
                _advance(cur[4:8], rows[t], f, full, size, tmp, tmp2, nxt[4:8], lo, hi)
        if not reached:
            nxt[sets:, lo:hi + 1] = _ZERO
        if lo <= gw <= hi:
            for h in range(sets):
                nxt[sets + h, gw] |= nxt[h, gw] & gb
                nxt[h, gw] &= ~gb
        alive = False
        for j in range(2 * sets):
            for i in range(lo, hi + 1):
                cur[j, i] = nxt[j, i]
                if nxt[j, i] != _ZERO:
                    alive = True
        if not alive:
            break
    return NO_ROUTE


@jit
def _walk_back(layers, spans, rest, rows, bwd, goal, heading, t, four, out_cells, out_heads):
    """:func:`.bitsets._walk_back` (and its 4-connected form): from a resting goal-reached
    state of layer ``t`` back to the start, into ``out_*``."""
    sets = 1 if four else 4
    lo, hi = spans[t, 0], spans[t, 1]
    top = rows.shape[2] - 1  # a swap row is read only at a bit its layer's set holds
    tmp = np.zeros(rest.shape[1], np.uint64)
    h = 0
    for hh in range(sets):
        if _meets(layers[t, sets + hh], rest[t], lo, hi):
            h = hh
            break
    for i in range(lo, hi + 1):
        tmp[i] = layers[t, sets + h, i] & rest[t, i]
    c = _lowest(tmp, lo, hi)
    k = t + 1
    g = 1
    out_cells[t] = c
    out_heads[t] = heading if four else h
    while t > 0:
        lo, hi = spans[t - 1, 0], spans[t - 1, 1]
        found = False
        pg_first = 1 if c == goal else g
        pg_count = 2 if c == goal else 1
        ng, nh, ncell = 0, 0, 0
        for pi in range(pg_count):
            pg = pg_first if pi == 0 else 0
            prev = layers[t - 1, pg * sets:(pg + 1) * sets]
            if four:
                if _bit(prev[0], c, lo, hi):
                    found, ng, nh, ncell = True, pg, 0, c
                else:
                    for d in range(4):
                        back = bwd[c * 4 + d]
                        if back >= 0 and _bit(prev[0], back, lo, hi) and _bit(rows[t - 1, d], back, 0, top):
                            found, ng, nh, ncell = True, pg, 0, back
                            break
            else:
                for j in range(3):
                    ph = h if j == 0 else ((h + 1) & 3 if j == 1 else (h - 1) & 3)
                    if _bit(prev[ph], c, lo, hi):
                        found, ng, nh, ncell = True, pg, ph, c
                        break
                if not found:
                    back = bwd[c * 4 + h]
                    if back >= 0 and _bit(prev[h], back, lo, hi) and _bit(rows[t - 1, h], back, 0, top):
                        found, ng, nh, ncell = True, pg, h, back
            if found:
                break
        g, h, c = ng, nh, ncell
        t -= 1
        out_cells[t] = c
        out_heads[t] = heading if four else h
    return k
