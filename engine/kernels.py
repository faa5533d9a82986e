"""Compiled kernels of the default mode's space-time search (numba), same answers as the Python.

:mod:`engine.astar` keeps the reference implementation of every search in Python; these are
line-for-line ports of :func:`~engine.astar.search_fast`'s hot loops (its A* phase, the bitset
search of :func:`~engine.astar.layered` and the walk back of its route, in both action models),
of the reverse breadth-first distance tables and of min_time's point-to-point search. They
return the same routes, state for state: the A* phase pops unique integer keys, so any binary
heap pops them in the order :mod:`heapq` does, and the bitsets are the same sets held in 64-bit
words instead of Python big ints. ``tests/test_kernels.py`` holds them to that.

The reference mode's :func:`~engine.astar.search_exact` is not compiled: its open list's ties
are decided by :mod:`heapq`'s layout, which the reference rows depend on digit for digit.

numba installs from a wheel (no compiler); without it, or with ``KARMA_DMAPF_JIT=0`` in the
environment, :data:`AVAILABLE` is False and the Python implementation runs instead. The
kernels compile on first use and are cached on disk (``cache=True``); :func:`engine.astar.warm_kernels`
compiles them up front, so that a fleet of agent processes started after it loads them instead.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager

import numpy as np

try:
    if os.environ.get("KARMA_DMAPF_JIT", "1") == "0":
        raise ImportError("disabled by KARMA_DMAPF_JIT=0")
    from numba import njit
    AVAILABLE = True
except ImportError:  # pragma: no cover - numba is a dependency; this is the documented way out
    AVAILABLE = False

    def njit(*args, **kwargs):
        """Stand-in decorator: the functions stay plain Python (never called by the searches)."""
        return (lambda f: f) if not (len(args) == 1 and callable(args[0])) else args[0]

@contextmanager
def compile_lock():
    """One process of this machine at a time compiles the kernels; the others wait, then load
    what it cached (a fleet of agents started together would otherwise each compile them, for
    about 12 s of CPU apiece). Without file locks (or a lock file one may not open) no lock."""
    try:
        import fcntl

        handle = open(os.path.join(tempfile.gettempdir(), "karma-dmapf-kernels.lock"), "a")
    except (ImportError, OSError):
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


#: Search outcomes other than a route's length in states.
NO_ROUTE, GO_LAYERED = -1, -3

_U1 = np.uint64(1)
_ZERO = np.uint64(0)
# The GIL stays held: the searches share scratch buffers (see engine.astar), and an agent's
# network callbacks may run on other threads.
_jit = njit(cache=True)


# --------------------------------------------------------------------------- distance tables
@_jit
def distances(back_start, back, goal, n_states):
    """Reverse breadth-first search over (cell, heading): actions from each state to ``goal``."""
    dist = np.full(n_states, -1, np.int32)
    queue = np.empty(n_states, np.int32)
    head = tail = 0
    for h in range(4):
        dist[goal * 4 + h] = 0
        queue[tail] = goal * 4 + h
        tail += 1
    while head < tail:
        s = queue[head]
        head += 1
        d = dist[s] + 1
        for k in range(back_start[s], back_start[s + 1]):
            p = back[k]
            if dist[p] < 0:
                dist[p] = d
                queue[tail] = p
                tail += 1
    return dist


@_jit
def _relax(heap, n, best, ns, ng, xs, ys, gx, gy):
    if ng < best[ns]:
        best[ns] = ng
        c = ns >> 2
        n = _push(heap, n, ((ng + abs(xs[c] - gx) + abs(ys[c] - gy)) << 42) | (ng << 21) | ns)
    return n


@_jit
def point_distance(fwd, xs, ys, start, heading, goal, four):
    """:func:`engine.astar._point_distance`: actions of the unobstructed time-optimal route from
    a pose to a cell (-1: none), by A* with the Manhattan distance (states < 2**21)."""
    if start == goal:
        return 0
    n_states = fwd.size
    best = np.full(n_states, 1 << 30, np.int64)
    heap = np.empty(5 * n_states + 1, np.int64)
    gx, gy = xs[goal], ys[goal]
    s0 = start * 4 + heading
    best[s0] = 0
    n = _push(heap, 0, ((abs(xs[start] - gx) + abs(ys[start] - gy)) << 42) | s0)
    low = (1 << 21) - 1
    while n > 0:
        key, n = _pop(heap, n)
        s = key & low
        g = (key >> 21) & low
        if g > best[s]:
            continue
        c = s >> 2
        if c == goal:
            return g
        h = s & 3
        if four:
            for m in range(4):
                nc = fwd[c * 4 + m]
                if nc >= 0:
                    n = _relax(heap, n, best, nc * 4 + h, g + 1, xs, ys, gx, gy)
        else:
            n = _relax(heap, n, best, c * 4 + ((h - 1) & 3), g + 1, xs, ys, gx, gy)
            n = _relax(heap, n, best, c * 4 + ((h + 1) & 3), g + 1, xs, ys, gx, gy)
            nc = fwd[c * 4 + h]
            if nc >= 0:
                n = _relax(heap, n, best, nc * 4 + h, g + 1, xs, ys, gx, gy)
    return -1


# --------------------------------------------------------------------------- the A* phase
@_jit
def _slot(keys, s, mask):
    i = (s * 2654435761) & mask
    while keys[i] != -1 and keys[i] != s:
        i = (i + 1) & mask
    return i


@_jit
def _push(heap, n, key):
    i = n
    while i > 0:
        up = (i - 1) >> 1
        if heap[up] <= key:
            break
        heap[i] = heap[up]
        i = up
    heap[i] = key
    return n + 1


@_jit
def _pop(heap, n):
    top = heap[0]
    n -= 1
    last = heap[n]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= n:
            break
        if child + 1 < n and heap[child + 1] < heap[child]:
            child += 1
        if heap[child] >= last:
            break
        heap[i] = heap[child]
        i = child
    heap[i] = last
    return top, n


@_jit
def _last_busy(occ, n_cells, cell, eff):
    for t in range(eff, -1, -1):
        if occ[t * n_cells + cell] != -1:
            return t
    return -1


@_jit
def _unwind(keys, vals, mask, sid, n_cells, out_cells, out_heads):
    k = 0
    s = sid
    while s != -1:
        k += 1
        s = vals[_slot(keys, s, mask)]
    s = sid
    for i in range(k - 1, -1, -1):
        out_cells[i] = (s >> 3) % n_cells
        out_heads[i] = (s >> 1) & 3
        s = vals[_slot(keys, s, mask)]
    return k


@_jit
def _offer(heap, n, keys, vals, mask, s, parent, key):
    """Push state ``s`` (first parent wins, as the Python's ``parent`` dict); the heap's size."""
    i = _slot(keys, s, mask)
    if keys[i] == s:
        return n
    keys[i] = s
    vals[i] = parent
    return _push(heap, n, key)


@_jit
def _banned(bans, code):
    """Whether a forward move's code is among the table's bans (a handful at most, sorted)."""
    for b in bans:
        if b == code:
            return True
        if b > code:
            return False
    return False


@_jit
def astar_phase(occ, n_cells, eff, fwd, dist, sid0, h0, goal, four, max_iterations, layered_after, sbits,
                bans, no_rest, heap, keys, vals, out_cells, out_heads):
    """:func:`engine.astar.search_fast` from its first pop until it would hand over: a route's
    length in states (written to ``out_*``), NO_ROUTE, or GO_LAYERED (at ``layered_after`` pops).
    It skips the Python's proof of hopelessness (see :func:`engine.astar._search_compiled`)."""
    mask = keys.size - 1
    keys[:] = -1
    tt_span = eff + 2
    smask = (np.int64(1) << sbits) - 1
    hbits = sid0 & 6
    heading = hbits >> 1
    n = _offer(heap, 0, keys, vals, mask, sid0, -1, ((h0 * tt_span + tt_span - 1) << sbits) | sid0)
    steps = 0
    while n > 0:
        steps += 1
        if steps > max_iterations:
            return NO_ROUTE
        if steps == layered_after:
            return GO_LAYERED
        key, n = _pop(heap, n)
        sid = key & smask
        q = sid >> 3
        t = q // n_cells
        c = q - t * n_cells
        hd = (sid >> 1) & 3
        gr = sid & 1
        if gr and not no_rest[c] and _last_busy(occ, n_cells, c, eff) < t:
            return _unwind(keys, vals, mask, sid, n_cells, out_cells, out_heads)
        nt = t + 1
        if nt > eff:
            continue
        nq = q + n_cells
        low = tt_span - 1 - nt
        if four:
            here_next = occ[nq]
            if here_next == -1:  # wait
                if gr or c == goal:
                    s, f = (nq << 3) | hbits | 1, nt
                else:
                    s, f = (nq << 3) | hbits, nt + dist[c * 4 + heading]
                if f <= eff:
                    n = _offer(heap, n, keys, vals, mask, s, sid, ((f * tt_span + low) << sbits) | s)
            for m in range(4):
                nc = fwd[c * 4 + m]
                if nc < 0:
                    continue
                ni = nq - c + nc
                if occ[ni] != -1:
                    continue
                a = occ[q - c + nc]
                if a != -1 and a == here_next:
                    continue
                if bans.size and _banned(bans, (q << 2) | m):
                    continue
                if gr or nc == goal:
                    s, f = (ni << 3) | hbits | 1, nt
                else:
                    s, f = (ni << 3) | hbits, nt + dist[nc * 4 + heading]
                if f <= eff:
                    n = _offer(heap, n, keys, vals, mask, s, sid, ((f * tt_span + low) << sbits) | s)
            continue
        c4 = c * 4
        if occ[nq] == -1:
            # wait, turn left, turn right: same cell, next layer
            for k in range(3):
                nh = hd if k == 0 else ((hd - 1) & 3 if k == 1 else (hd + 1) & 3)
                if gr or c == goal:
                    s = (nq << 3) | (nh << 1) | 1
                    n = _offer(heap, n, keys, vals, mask, s, sid, ((nt * tt_span + low) << sbits) | s)
                else:
                    f = nt + dist[c4 + nh]
                    if f <= eff:
                        s = (nq << 3) | (nh << 1)
                        n = _offer(heap, n, keys, vals, mask, s, sid, ((f * tt_span + low) << sbits) | s)
        nc = fwd[c4 + hd]
        if nc >= 0:
            ni = nq - c + nc
            if occ[ni] == -1:
                a = occ[q - c + nc]
                if (a == -1 or a != occ[nq]) and not (bans.size and _banned(bans, (q << 2) | hd)):
                    if gr or nc == goal:
                        s = (ni << 3) | (hd << 1) | 1
                        f = nt
                    else:
                        s = (ni << 3) | (hd << 1)
                        f = nt + dist[nc * 4 + hd]
                    if f <= eff:
                        n = _offer(heap, n, keys, vals, mask, s, sid, ((f * tt_span + low) << sbits) | s)
    return NO_ROUTE


# --------------------------------------------------------------------------- bitsets in words
# A set of cells is an array of 64-bit words (cell c is bit c & 63 of word c >> 6). The searches
# spread from one start cell by at most one cell a layer, so every loop runs over the words
# lo..hi the sets can have reached, widened by ``_reach`` words a layer; every buffer is zero
# outside the words written so far, and the range only grows.
@_jit
def _reach(size):
    """Words a set can spread into in one layer (a move of ``size`` bits, across a column)."""
    return (size >> 6) + 1


@_jit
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


@_jit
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


@_jit
def _any(x, lo, hi):
    for i in range(lo, hi + 1):
        if x[i] != _ZERO:
            return True
    return False


@_jit
def _meets(x, y, lo, hi):
    for i in range(lo, hi + 1):
        if x[i] & y[i] != _ZERO:
            return True
    return False


@_jit
def _bit(x, c, lo, hi):
    """Bit ``c`` of a set whose words lo..hi are the only ones written."""
    i = c >> 6
    return lo <= i <= hi and (x[i] >> np.uint64(c & 63)) & _U1 != _ZERO


@_jit
def _lowest(x, lo, hi):
    for i in range(lo, hi + 1):
        v = x[i]
        if v != _ZERO:
            b = 0
            while (v >> np.uint64(b)) & _U1 == _ZERO:
                b += 1
            return i * 64 + b
    return -1


@_jit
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


@_jit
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


@_jit
def _swap_rows(masks, occ, fwd, n_cells, moves, t, frontier, bans, rows, lo, hi):
    """:func:`engine.astar._swap_rows` into ``rows[0..3]``, over words lo..hi."""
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


@_jit
def _advance(x, k, f, full, size, tmp, tmp2, out, lo, hi):
    """One layer of the rotating robots' reachable sets: per heading, wait or turn into it, or
    move forward along it where the swap rows ``k`` allow (:func:`engine.astar.layered`)."""
    for h in range(4):
        for i in range(lo, hi + 1):
            tmp[i] = x[h, i] & k[h, i]
        _shifted(tmp, h, size, full, tmp2, lo, hi)
        left, right = (h + 1) & 3, (h - 1) & 3
        for i in range(lo, hi + 1):
            out[h, i] = (x[h, i] | x[left, i] | x[right, i] | tmp2[i]) & f[i]


@_jit
def _advance_four(x, k, f, full, size, tmp, tmp2, out, lo, hi):
    """One layer of a 4-connected robot's reachable set (:func:`engine.astar._layered_four`)."""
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


@_jit
def layered(masks, occ, fwd, bwd, n_cells, full, restable, moves, size, start, heading, goal, eff, four, bans,
            out_cells, out_heads):
    """:func:`engine.astar.layered` (and its 4-connected form) with its walk back: the route's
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


@_jit
def _walk_back(layers, spans, rest, rows, bwd, goal, heading, t, four, out_cells, out_heads):
    """:func:`engine.astar._walk_back` (and ``_walk_back_four``): from a resting goal-reached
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


if __name__ == "__main__":  # python -m karma_dmapf.engine.kernels: fill the cache (the Dockerfile does)
    from karma_dmapf.engine.astar import warm_kernels

    print("search kernels:", "compiled and cached" if warm_kernels() else
          "not in use (numba is missing or KARMA_DMAPF_JIT=0), the Python searches run")
