"""When the fast searches run in the compiled kernels, and the compiled side of their hand-over.

Loading numba and the kernels costs a fresh process about half a second (numba's first call
builds its typing tables; every kernel then loads from the disk cache), more than a whole run on
the paper's small squares spends searching in Python. So by default (``use_compiled(None)``) a
process loads them only where they repay it: at the first search on a floor of
:data:`LARGE_FLOOR` cells or more, or once its Python fast searches have taken
:data:`PYTHON_BUDGET` seconds. The routes are the same either way (``tests/test_kernels.py``).
"""

from __future__ import annotations

from array import array
from typing import TYPE_CHECKING

import karma_dmapf.engine.search.limits as limits
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Table
from karma_dmapf.engine.search.tables import back, consts, move_dirs, stays

if TYPE_CHECKING:
    import numpy as np

#: Floors from this many cells on load the kernels at their first search: on the paper's 15x15
#: square (225 cells) a run with 80 robots saves more than loading costs (12 000 searches, each
#: 95 -> 24 µs).
LARGE_FLOOR = 200
#: Seconds of Python fast searches after which a process on smaller floors loads the kernels.
#: Compiled, a search there takes about a quarter of its Python time (10x10: 53 -> 14 µs), so
#: after this budget the Python has cost about as much more as loading does (0.4 to 0.6 s, numba
#: imported and its first call made): the ski-rental rule, which never pays more than twice the
#: better choice. A 10x10/30 run searches 0.15 to 0.25 s, so a process switches in its third.
PYTHON_BUDGET = 0.5

#: use_compiled's choice: True, False, or None (as the work decides).
_choice: bool | None = None
#: the kernel modules once loaded (False: numba missing or KARMA_DMAPF_JIT=0; None: not asked yet)
_kernels = None
_bitsets = None
_python_seconds = 0.0


def use_compiled(on: bool | None) -> None:
    """Whether the fast searches run compiled: True on every floor, False never (an agent process
    planning for one robot, where numba would cost ~170 MB and 0.7 s to start), None where it
    repays (the default); the routes are the same either way."""
    global _choice
    _choice = on


def kernels_for(grid: Grid):
    """The kernels module if this floor's searches run compiled now (loaded on first need), else None."""
    if _choice is False:
        return None
    if _choice is None and grid.cells < LARGE_FLOOR and _python_seconds < PYTHON_BUDGET:
        return None
    return load()


def load():
    """The kernels module, imported (with numba) on the first call; None where unavailable."""
    global _kernels, _bitsets
    if _kernels is None:
        try:
            import karma_dmapf.engine.search.kernels as kernels
        except ImportError:  # pragma: no cover - numba is a dependency
            _kernels = False
        else:
            if kernels.AVAILABLE:
                import karma_dmapf.engine.search.bitset_kernels as bitsets

                _kernels, _bitsets = kernels, bitsets
            else:
                _kernels = False
    return _kernels or None


def charge(seconds: float) -> None:
    """Count the time of a fast search run in Python towards :data:`PYTHON_BUDGET`."""
    global _python_seconds
    _python_seconds += seconds


class GridArrays:
    """A floor's tables as the kernels take them: the move table of :mod:`.tables` (per heading the
    headings of the stays, then the directions of the moves), forward and
    backward moves, the reverse-move lists (CSR) of the distance tables, and the bitsets of
    :func:`.tables.consts` in 64-bit words."""

    __slots__ = ("model", "n_stays", "fwd", "bwd", "xs", "ys", "back_start", "back", "words", "full", "moves",
                 "restable", "no_rest")

    def __init__(self, grid: Grid) -> None:
        import numpy as np

        # one array a table, as each array a kernel takes costs its call ~0.3 µs to unbox
        heads, dirs = stays(grid), move_dirs(grid)
        self.model, self.n_stays = np.array([a + b for a, b in zip(heads, dirs)], np.int64), len(heads[0])
        self.fwd = np.array(grid.fwd, np.int32)
        self.bwd = np.array(grid.bwd, np.int32)
        self.xs, self.ys = np.array(grid.xs, np.int64), np.array(grid.ys, np.int64)
        rev = back(grid)
        self.back_start = np.cumsum([0] + [len(b) for b in rev], dtype=np.int64)
        self.back = np.array([p for b in rev for p in b], np.int32)
        self.words = (grid.cells + 63) // 64
        full, moves, restable = consts(grid)
        self.full = words([full], self.words)[0]
        self.restable = words([restable], self.words)[0]
        self.no_rest = np.zeros(grid.cells, np.uint8)
        self.no_rest[sorted(grid.no_rest)] = 1
        self.moves = words(list(moves), self.words)


_ARRAYS: dict[str, GridArrays] = {}


def arrays(grid: Grid) -> GridArrays:
    """The floor's :class:`GridArrays` (made once per floor)."""
    ga = _ARRAYS.get(grid.key)
    if ga is None:
        ga = _ARRAYS[grid.key] = GridArrays(grid)
    return ga


def words(ints: list[int], n_words: int) -> np.ndarray:
    """Big-int bitsets as rows of 64-bit words, least significant word first."""
    import numpy as np

    raw = b"".join(x.to_bytes(n_words * 8, "little") for x in ints)
    return np.frombuffer(raw, "<u8").astype(np.uint64, copy=False).reshape(len(ints), n_words)


class _Scratch:
    """The compiled A* phase's buffers, reused by every search of this process: its open list,
    its first-parent hash (a power of two, at most a third full), the route it writes."""

    def __init__(self, depth: int) -> None:
        import numpy as np

        pushes = 1 + 5 * limits.LAYERED_AFTER  # at most five successors per pop before the hand-over
        self.heap = np.empty(pushes, np.int64)
        self.keys = np.empty(1 << (3 * pushes).bit_length(), np.int64)
        self.vals = np.empty(self.keys.size, np.int64)
        self.cells = np.empty(depth + 1, np.int32)
        self.heads = np.empty(depth + 1, np.int32)
        self.no_bans = np.empty(0, np.int64)  # what a table without bans hands the kernels
        self.layered_after = limits.LAYERED_AFTER


_SCRATCH: list[_Scratch] = []
assert array("i").itemsize == 4, "reservation tables are read by the kernels as 32-bit ints"


def search(kernels, grid: Grid, start: int, heading: int, goal: int, table: Table, eff: int, max_iterations: int,
           sid0: int, h0: int, sbits: int, dist: np.ndarray) -> list[int] | None:
    """:func:`.fast.search_fast` after its preamble, in the kernels (the Python's route)."""
    ga = arrays(grid)
    layered_after = limits.LAYERED_AFTER
    if not _SCRATCH or _SCRATCH[0].cells.size <= eff or _SCRATCH[0].layered_after != layered_after:
        _SCRATCH[:] = [_Scratch(eff)]
    sc = _SCRATCH[0]
    np = kernels.np
    occ = np.frombuffer(table.occ, np.int32)
    n_cells = grid.cells
    # No proof of hopelessness at PROOF_AFTER pops: it only ever answers "no route", which the
    # layered search, exact, answers as well; compiled, the layered search costs less than the
    # proof it would spare (the same answers, 10 % more ticks/s on the warehouse maps).
    bans = np.array(sorted(table.bans), np.int64) if table.bans else sc.no_bans
    k = kernels.astar_phase(occ, n_cells, eff, ga.fwd, ga.model, ga.n_stays, dist, sid0, h0, goal, max_iterations,
                            layered_after, sbits, bans, ga.no_rest, sc.heap, sc.keys, sc.vals, sc.cells, sc.heads)
    if k == kernels.GO_LAYERED:
        masks = words(table.masks[: eff + 1], ga.words)
        k = _bitsets.layered(masks, occ, ga.fwd, ga.bwd, n_cells, ga.full, ga.restable, ga.moves, grid.height,
                             start, heading, goal, eff, grid.four, bans, sc.cells, sc.heads)
    if k < 0:
        return None
    return grid.route(sc.cells[:k].tolist(), sc.heads[:k].tolist())
