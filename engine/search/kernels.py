"""Compiled kernels of the default mode's space-time search (numba), the same answers as the Python.

The Python of every search is the reference (:mod:`.fast`, :mod:`.bitsets`, :mod:`.distances`);
these are line-for-line ports of its hot loops: the A* phase of :func:`~.fast.search_fast`, the
reverse breadth-first distance tables and min_time's point-to-point search here, the layered bitset
search and its walk back in :mod:`.bitset_kernels`, in both action models. They return the same
routes, state for state: the A* phase pops unique integer keys, so any binary heap pops them in
the order :mod:`heapq` does, and the bitsets are the same sets held in 64-bit words instead of
Python big ints. ``tests/test_kernels.py`` holds them to that.

The reference mode's :func:`~.exact.search_exact` is not compiled: its open list's ties are decided
by :mod:`heapq`'s layout, which the reference rows depend on digit for digit.

numba installs from a wheel (no compiler); without it, or with ``KARMA_DMAPF_JIT=0`` in the
environment, :data:`AVAILABLE` is False and the Python runs instead. :mod:`.compiled` decides when
a process loads these. The kernels compile on first use and are cached on disk (``cache=True``);
``python -m karma_dmapf.engine.search`` compiles them up front (the Dockerfile does), so that the
processes started after it load them instead.

numba's cache is invalidated by changes to a kernel's own file only, so every kernel calls
kernels of its own module and nothing else.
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

# The GIL stays held: the searches share scratch buffers (see .compiled), and an agent's
# network callbacks may run on other threads.
jit = njit(cache=True)


# --------------------------------------------------------------------------- distance tables
@jit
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


@jit
def _relax(heap, n, best, ns, ng, xs, ys, gx, gy):
    if ng < best[ns]:
        best[ns] = ng
        c = ns >> 2
        n = _push(heap, n, ((ng + abs(xs[c] - gx) + abs(ys[c] - gy)) << 42) | (ng << 21) | ns)
    return n


@jit
def point_distance(fwd, model, n_stays, xs, ys, start, heading, goal):
    """:func:`.distances.point_distance`: actions of the unobstructed time-optimal route from
    a pose to a cell (-1: none), by A* with the Manhattan distance (states < 2**21), over the
    move table as :func:`astar_phase` takes it."""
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
        for j in range(n_stays):
            if model[h, j] != h:
                n = _relax(heap, n, best, c * 4 + model[h, j], g + 1, xs, ys, gx, gy)
        for j in range(n_stays, model.shape[1]):
            nc = fwd[c * 4 + model[h, j]]
            if nc >= 0:
                n = _relax(heap, n, best, nc * 4 + h, g + 1, xs, ys, gx, gy)
    return -1


# --------------------------------------------------------------------------- the A* phase
@jit
def _slot(keys, s, mask):
    i = (s * 2654435761) & mask
    while keys[i] != -1 and keys[i] != s:
        i = (i + 1) & mask
    return i


@jit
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


@jit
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


@jit
def _last_busy(occ, n_cells, cell, eff):
    for t in range(eff, -1, -1):
        if occ[t * n_cells + cell] != -1:
            return t
    return -1


@jit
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


@jit
def _offer(heap, n, keys, vals, mask, s, parent, key):
    """Push state ``s`` (first parent wins, as the Python's ``parent`` dict); the heap's size."""
    i = _slot(keys, s, mask)
    if keys[i] == s:
        return n
    keys[i] = s
    vals[i] = parent
    return _push(heap, n, key)


@jit
def _banned(bans, code):
    """Whether a forward move's code is among the table's bans (a handful at most, sorted)."""
    for b in bans:
        if b == code:
            return True
        if b > code:
            return False
    return False


@jit
def astar_phase(occ, n_cells, eff, fwd, model, n_stays, dist, sid0, h0, goal, max_iterations, layered_after, sbits,
                bans, no_rest, heap, keys, vals, out_cells, out_heads):
    """:func:`.fast.search_fast` from its first pop until it would hand over: a route's
    length in states (written to ``out_*``), NO_ROUTE, or GO_LAYERED (at ``layered_after`` pops).
    One loop for every action model, driven by its move table ``model`` (:class:`.compiled.GridArrays`):
    per heading, the headings after its stays (a wait, the turns), then the directions of its moves
    (``fwd`` tells where they lead); as fast as the branch per model it replaced (-3 to +3 % on long
    recorded searches). It skips the Python's proof of hopelessness (see :func:`.compiled.search`)."""
    mask = keys.size - 1
    keys[:] = -1
    tt_span = eff + 2
    smask = (np.int64(1) << sbits) - 1
    n_steps = model.shape[1]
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
        c4 = c * 4
        here_next = occ[nq]
        if here_next == -1:
            # the stays (a wait, the turns): same cell, next layer
            if gr or c == goal:
                sb = (nq << 3) | 1
                kb = (nt * tt_span + low) << sbits
                for j in range(n_stays):
                    s = sb | (model[hd, j] << 1)
                    n = _offer(heap, n, keys, vals, mask, s, sid, kb | s)
            else:
                sb = nq << 3
                for j in range(n_stays):
                    nh = model[hd, j]
                    f = nt + dist[c4 + nh]
                    if f <= eff:
                        s = sb | (nh << 1)
                        n = _offer(heap, n, keys, vals, mask, s, sid, ((f * tt_span + low) << sbits) | s)
        hbits = hd << 1
        for j in range(n_stays, n_steps):
            d = model[hd, j]
            nc = fwd[c4 + d]
            if nc < 0:
                continue
            ni = nq - c + nc
            if occ[ni] != -1:
                continue
            a = occ[q - c + nc]
            if a != -1 and a == here_next:
                continue
            if bans.size and _banned(bans, (q << 2) | d):
                continue
            if gr or nc == goal:
                s, f = (ni << 3) | hbits | 1, nt
            else:
                s, f = (ni << 3) | hbits, nt + dist[nc * 4 + hd]
            if f <= eff:
                n = _offer(heap, n, keys, vals, mask, s, sid, ((f * tt_span + low) << sbits) | s)
    return NO_ROUTE
