"""Lookups the searches share: per floor the reverse moves, the bitset constants and the neighbours
(built once per floor, keyed by :attr:`Grid.key`), per reservation table a cell's last busy layer."""

from __future__ import annotations

from karma_dmapf.engine.grid import STRIDE, Grid

_BACK: dict[str, list[list[int]]] = {}
_MASKS: dict[str, tuple[int, tuple[int, int, int, int], int]] = {}
_NEIGHBOURS: dict[str, list[tuple[tuple[int, int], ...]]] = {}


def last_busy(occ, n_cells: int, cell: int, eff: int) -> int:
    """The last layer up to ``eff`` in which a cell is taken (-1: free throughout). A route may
    rest on the cell from any later time on: the reach-then-rest goal test."""
    for t in range(eff, -1, -1):
        if occ[t * n_cells + cell] != -1:
            return t
    return -1


def back(grid: Grid) -> list[list[int]]:
    """Per state, the states one action leads from into it (the reverse moves)."""
    rev = _BACK.get(grid.key)
    if rev is None:
        n = grid.cells
        rev = [[] for _ in range(n * 4)]
        succ = grid.succ
        for s in range(n * 4):
            for a in grid.actions:
                nxt = succ[s * STRIDE + a]
                if nxt != s:
                    rev[nxt].append(s)
        _BACK[grid.key] = rev
    return rev


def consts(grid: Grid) -> tuple[int, tuple[int, int, int, int], int]:
    """The floor as bitsets (bit = cell): its free cells, per heading the cells a move along it may
    leave, and the free cells a route may end on."""
    # ``full`` leaves obstacles out of every layer's free set; ``moves[h]`` (stays on the floor,
    # enters no obstacle, follows the lanes) keeps a shifted set from wrapping round a column's
    # end; ``restable`` leaves out the lanes' junctions.
    got = _MASKS.get(grid.key)
    if got is None:
        blocked, fwd = grid.blocked, grid.fwd
        full = sum(1 << c for c in range(grid.cells) if c not in blocked)
        moves = tuple(sum(1 << c for c in range(grid.cells) if fwd[c * 4 + h] >= 0) for h in range(4))
        restable = full & ~sum(1 << c for c in grid.no_rest)
        got = _MASKS[grid.key] = (full, moves, restable)
    return got


def neighbours(grid: Grid) -> list[tuple[tuple[int, int], ...]]:
    """Per cell, the (heading, cell ahead) pairs that stay on the grid."""
    nb = _NEIGHBOURS.get(grid.key)
    if nb is None:
        fwd = grid.fwd
        nb = _NEIGHBOURS[grid.key] = [tuple((h, fwd[c * 4 + h]) for h in range(4) if fwd[c * 4 + h] >= 0)
                                       for c in range(grid.cells)]
    return nb


def behind(grid: Grid, cell: int, heading: int) -> int:
    """The cell from which a forward move along ``heading`` ends on ``cell`` (-1: none)."""
    return grid.bwd[cell * 4 + heading]
