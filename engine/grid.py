"""The warehouse floor: a square 4-connected grid whose outer ring is the border (MODEL.md §1).

Everything here is precomputed once per size so that the planners only index lists.
"""

from __future__ import annotations

from functools import lru_cache

from engine.types import DIRS, Pose


class Grid:
    """A G×G grid with no static obstacles; cells are ``x * G + y``."""

    __slots__ = ("size", "cells", "xs", "ys", "fwd", "task_cells", "parking_offsets")

    def __init__(self, size: int) -> None:
        if size < 3:
            raise ValueError(f"grid side must be at least 3 (base size 1 plus the border), got {size}")
        self.size = size
        self.cells = size * size
        self.xs = [c // size for c in range(self.cells)]
        self.ys = [c % size for c in range(self.cells)]
        # fwd[c*4 + h]: the cell one step ahead, or -1 off the grid.
        fwd = []
        for c in range(self.cells):
            x, y = self.xs[c], self.ys[c]
            for dx, dy in DIRS:
                nx, ny = x + dx, y + dy
                fwd.append(nx * size + ny if 0 <= nx < size and 0 <= ny < size else -1)
        self.fwd = fwd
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

    def parking_candidates(self, origin: int) -> list[int]:
        """Cells within ±2 of origin, in the ranking order of MODEL.md §12."""
        x0, y0, n = self.xs[origin], self.ys[origin], self.size
        return [
            (x0 + dx) * n + (y0 + dy)
            for dx, dy in self.parking_offsets
            if 0 <= x0 + dx < n and 0 <= y0 + dy < n
        ]

    def pose_cell(self, pose: Pose) -> int:
        """Cell index of a pose."""
        return pose.x * self.size + pose.y


@lru_cache(maxsize=32)
def grid_of(size: int) -> Grid:
    """Shared, immutable grid for a side length."""
    return Grid(size)


def travel_estimate(grid: Grid, a: int, heading: int, b: int) -> int:
    """Assignment travel estimate of MODEL.md §6: Manhattan plus the turns to the first move."""
    dx = grid.xs[b] - grid.xs[a]
    dy = grid.ys[b] - grid.ys[a]
    move = abs(dx) + abs(dy)
    if move == 0:
        return 0
    if abs(dx) > abs(dy):
        need = 1 if dx > 0 else 3
    else:
        need = 0 if dy > 0 else 2
    diff = abs(heading - need)
    return move + min(diff, 4 - diff)
