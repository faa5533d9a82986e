"""Lookups the searches share: the action model's move table, and per floor the moves it allows, the
reverse moves, the bitset constants and the neighbours (built once per floor, keyed by
:attr:`Grid.key`); per reservation table, a cell's last busy layer.

Every search expands a state the same way, whatever the model: the *stays* (a wait, and the turns
of rotating robots) keep the cell and may change the heading; the *moves* (a forward move, or
4-connected robots' four) change the cell and keep the heading. The tables here list both in the
model's action order, so that one loop serves every model where that costs no speed (the A*
loops, the descent on an empty table, the point distances; not the layered search, see
:mod:`.bitsets`).
"""

from __future__ import annotations

from karma_dmapf.engine.grid import STRIDE, Grid
from karma_dmapf.engine.types import Action, turned

_AHEAD: dict[str, list[tuple[tuple[int, int], ...]]] = {}
_BACK: dict[str, list[list[int]]] = {}
_MASKS: dict[str, tuple[int, tuple[int, int, int, int], int]] = {}
_NEIGHBOURS: dict[str, list[tuple[tuple[int, int], ...]]] = {}
_STEPS: dict[tuple, tuple] = {}


def last_busy(occ, n_cells: int, cell: int, eff: int) -> int:
    """The last layer up to ``eff`` in which a cell is taken (-1: free throughout). A route may
    rest on the cell from any later time on: the reach-then-rest goal test."""
    for t in range(eff, -1, -1):
        if occ[t * n_cells + cell] != -1:
            return t
    return -1


def _direction(action: int, heading: int) -> int:
    """The direction a move action goes from a heading (-1: the action keeps the cell)."""
    if action == Action.FORWARD:
        return heading
    return action - Action.MOVE_N if action >= Action.MOVE_N else -1


def steps(grid: Grid) -> tuple[tuple[tuple[tuple[int, int], ...], ...], tuple[tuple[tuple[int, int], ...], ...]]:
    """The action model's move table: per heading, its stays as (heading after, action), a wait
    first, and its moves as (direction, action) (``grid.fwd`` tells where each leads), each in
    the model's action order."""
    return _model(grid.actions)[:2]


def stays(grid: Grid) -> tuple[tuple[int, ...], ...]:
    """Per heading, the headings a robot can have one step later on the same cell (:func:`steps`)."""
    return _model(grid.actions)[2]


def move_dirs(grid: Grid) -> tuple[tuple[int, ...], ...]:
    """Per heading, the directions of the model's moves (:func:`steps`)."""
    return _model(grid.actions)[3]


def _model(actions: tuple[int, ...]) -> tuple:
    got = _STEPS.get(actions)
    if got is None:
        stay = tuple(tuple((turned(h, a), int(a)) for a in actions if _direction(a, h) < 0) for h in range(4))
        move = tuple(tuple((_direction(a, h), int(a)) for a in actions if _direction(a, h) >= 0) for h in range(4))
        got = _STEPS[actions] = (stay, move, tuple(tuple(nh for nh, _ in r) for r in stay),
                                 tuple(tuple(d for d, _ in r) for r in move))
    return got


def ahead(grid: Grid) -> list[tuple[tuple[int, int], ...]]:
    """Per state (cell * 4 + heading), the moves the floor allows from it: (cell, direction)."""
    got = _AHEAD.get(grid.key)
    if got is None:
        fwd, dirs = grid.fwd, move_dirs(grid)
        got = _AHEAD[grid.key] = [tuple((fwd[(s >> 2) * 4 + d], d) for d in dirs[s & 3] if fwd[(s >> 2) * 4 + d] >= 0)
                                  for s in range(grid.cells * 4)]
    return got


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
