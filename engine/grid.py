"""The warehouse floor: a square 4-connected grid whose outer ring is the border (MODEL.md §1),
and the one rule of how an action moves a robot on it.

Everything here is precomputed once per floor so that the planners only index lists.
"""

from __future__ import annotations

from functools import lru_cache

from engine.types import DIRS, Action, turned

#: Actions in the order every enumeration uses (a wait before a forward move that goes nowhere).
ACTIONS = (Action.WAIT, Action.LEFT, Action.RIGHT, Action.FORWARD)


class Grid:
    """A G×G grid with no static obstacles; cells are ``x * G + y``, states ``cell * 4 + heading``."""

    __slots__ = ("size", "cells", "xs", "ys", "fwd", "succ", "_action_of", "task_cells", "parking_offsets",
                 "_travel")

    def __init__(self, size: int) -> None:
        if size < 3:
            raise ValueError(f"grid side must be at least 3 (base size 1 plus the border), got {size}")
        self.size = size
        self.cells = size * size
        self.xs = [c // size for c in range(self.cells)]
        self.ys = [c % size for c in range(self.cells)]
        self._travel: list | None = None
        # fwd[c*4 + h]: the cell one step ahead, or -1 off the floor (the search kernels' copy of
        # the forward part of :meth:`move`).
        fwd = []
        for c in range(self.cells):
            x, y = self.xs[c], self.ys[c]
            for dx, dy in DIRS:
                nx, ny = x + dx, y + dy
                fwd.append(nx * size + ny if 0 <= nx < size and 0 <= ny < size else -1)
        self.fwd = fwd
        # succ[state*4 + action]: the state after the action, tabulated from :meth:`move`;
        # _action_of[(state, next state)]: the action that leads there (a wait where a blocked
        # forward move would too).
        self.succ = []
        self._action_of: dict[int, int] = {}
        n_states = self.cells * 4
        for s in range(n_states):
            for a in ACTIONS:
                c, h = self.move(s >> 2, s & 3, a)
                nxt = c * 4 + h
                self.succ.append(nxt)
                self._action_of.setdefault(s * n_states + nxt, int(a))
        # Pickup and delivery cells never lie on the border ring.
        self.task_cells = [
            c for c in range(self.cells)
            if 0 < self.xs[c] < size - 1 and 0 < self.ys[c] < size - 1
        ]
        # Parking candidates (MODEL.md §12): dx outer, dy inner, then a stable sort by
        # squared distance; the order is the same for every origin.
        offs = [(dx, dy) for dx in range(-2, 3) for dy in range(-2, 3) if (dx, dy) != (0, 0)]
        offs.sort(key=lambda d: d[0] * d[0] + d[1] * d[1])
        self.parking_offsets = tuple(offs)

    # ------------------------------------------------------------------ the move rule
    def move(self, cell: int, heading: int, action: int) -> tuple[int, int]:
        """(cell, heading) after one action: turns turn, a forward move goes one cell along the
        heading, and one that would leave the floor leaves the robot where it is (MODEL.md §2)."""
        if action == Action.FORWARD:
            ahead = self.fwd[cell * 4 + heading]
            return (cell if ahead < 0 else ahead), heading
        return cell, turned(heading, action)

    def action_between(self, cell: int, heading: int, next_cell: int, next_heading: int) -> int | None:
        """The action that moves a robot from one state to the next, or None if no action does."""
        n = self.cells * 4
        return self._action_of.get((cell * 4 + heading) * n + next_cell * 4 + next_heading)

    def replay(self, cell: int, heading: int, actions) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """States (cells, headings) visited by a route, start included."""
        succ = self.succ
        s = cell * 4 + heading
        cells, heads = [cell], [heading]
        for a in actions:
            s = succ[s * 4 + a]
            cells.append(s >> 2)
            heads.append(s & 3)
        return tuple(cells), tuple(heads)

    def route(self, cells, heads) -> list[int]:
        """Actions that lead through a list of (cell, heading) states."""
        n = self.cells * 4
        of = self._action_of
        prev = cells[0] * 4 + heads[0]
        out = []
        for c, h in zip(cells[1:], heads[1:]):
            s = c * 4 + h
            out.append(of[prev * n + s])
            prev = s
        return out

    # ------------------------------------------------------------------ geometry
    def cell(self, x: int, y: int) -> int:
        """Cell index of (x, y)."""
        return x * self.size + y

    def xy(self, cell: int) -> tuple[int, int]:
        """Coordinates of a cell index."""
        return self.xs[cell], self.ys[cell]

    def in_bounds(self, x: int, y: int) -> bool:
        """Whether (x, y) lies on the grid."""
        return 0 <= x < self.size and 0 <= y < self.size

    def is_border(self, cell: int) -> bool:
        """Whether a cell lies on the outer ring."""
        x, y = self.xs[cell], self.ys[cell]
        return x == 0 or y == 0 or x == self.size - 1 or y == self.size - 1

    def manhattan(self, a: int, b: int) -> int:
        """Manhattan distance between two cells."""
        return abs(self.xs[a] - self.xs[b]) + abs(self.ys[a] - self.ys[b])

    def travel_table(self) -> list[list[list[int]]]:
        """:func:`travel_estimate` tabulated: ``[heading][dx + G - 1][dy + G - 1]`` (made once)."""
        if self._travel is None:
            span = range(-(self.size - 1), self.size)
            self._travel = [[[travel_estimate(dx, dy, h) for dy in span] for dx in span] for h in range(4)]
        return self._travel

    def parking_candidates(self, origin: int) -> list[int]:
        """Cells within ±2 of origin, in the ranking order of MODEL.md §12."""
        x0, y0, n = self.xs[origin], self.ys[origin], self.size
        return [
            (x0 + dx) * n + (y0 + dy)
            for dx, dy in self.parking_offsets
            if 0 <= x0 + dx < n and 0 <= y0 + dy < n
        ]


@lru_cache(maxsize=32)
def grid_of(size: int) -> Grid:
    """Shared, immutable grid for a side length."""
    return Grid(size)


def travel_estimate(dx: int, dy: int, heading: int) -> int:
    """Assignment travel estimate of MODEL.md §6 over an offset (dx, dy): the Manhattan distance
    plus the quarter turns from the heading to the first move's (along the longer axis, y on a
    tie); 0 for no offset."""
    if dx == 0 and dy == 0:
        return 0
    first = ((1 if dx > 0 else -1), 0) if abs(dx) > abs(dy) else (0, (1 if dy > 0 else -1))
    diff = abs(heading - DIRS.index(first))
    return abs(dx) + abs(dy) + min(diff, 4 - diff)
