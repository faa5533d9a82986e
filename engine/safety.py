"""The safety checker: what went wrong in one tick, as data, never an assertion."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from karma_dmapf.engine.grid import Grid


@dataclass(frozen=True, slots=True)
class Violation:
    """One broken rule at one tick."""

    tick: int
    kind: str  # "vertex", "swap", "illegal_move", "out_of_grid", "obstacle"
    agents: tuple[int, ...]
    cell: tuple[int, int] | None = None

    def describe(self) -> str:
        """One human-readable line."""
        where = f" at {self.cell}" if self.cell is not None else ""
        return f"t={self.tick}: {self.kind} of agent(s) {', '.join(map(str, self.agents))}{where}"


def _on(grid: Grid, x: int, y: int, heading: int) -> bool:
    return grid.in_bounds(x, y) and heading in (0, 1, 2, 3)


def check_tick(grid: Grid, tick: int, before: dict[int, tuple[int, int, int]],
               after: dict[int, tuple[int, int, int]],
               stopped: Mapping[tuple[int, int], int] | None = None) -> list[Violation]:
    """Vertex and swap conflicts, illegal moves, positions off the grid and on obstacles, from two
    snapshots.

    Poses are (x, y, heading); a move is legal when some action leads from the pose before to
    the pose after (:meth:`Grid.move`). Agents missing from ``before`` are only checked for
    vertex conflicts and bounds. ``stopped`` maps the cells stopped robots block to their ids:
    a robot on one of them has run into a stopped robot (a vertex conflict).
    """
    out: list[Violation] = []
    seen: dict[tuple[int, int], int] = {}
    width, height, blocked = grid.width, grid.height, grid.blocked
    for aid in sorted(after):
        x, y, h = after[aid]
        on_grid = 0 <= x < width and 0 <= y < height and h in (0, 1, 2, 3)
        if not on_grid:
            out.append(Violation(tick, "out_of_grid", (aid,), (x, y)))
        elif x * height + y in blocked:
            out.append(Violation(tick, "obstacle", (aid,), (x, y)))
            on_grid = False  # and the move there is illegal too
        other = seen.get((x, y))
        if stopped and (x, y) in stopped:
            out.append(Violation(tick, "vertex", (stopped[(x, y)], aid), (x, y)))
        if other is not None:
            out.append(Violation(tick, "vertex", (other, aid), (x, y)))
        else:
            seen[(x, y)] = aid
        prev = before.get(aid)
        if prev is None:
            continue
        px, py, ph = prev
        if not on_grid or not _on(grid, px, py, ph) or \
                grid.action_between(px * height + py, ph, x * height + y, h) is None:
            out.append(Violation(tick, "illegal_move", (aid,), (x, y)))
    by_cell = {(p[0], p[1]): aid for aid, p in before.items()}
    for aid in sorted(after):
        prev = before.get(aid)
        if prev is None:
            continue
        x, y, _ = after[aid]
        if (x, y) == (prev[0], prev[1]):
            continue
        other = by_cell.get((x, y))
        if other is not None and other != aid and other > aid and other in after:
            ox, oy, _ = after[other]
            if (ox, oy) == (prev[0], prev[1]):
                out.append(Violation(tick, "swap", (aid, other), (x, y)))
    return out


def starving(grid: Grid, tick: int, holders: list[tuple[int, int, int]]) -> list[int]:
    """Agents holding a task longer than 4 × its unobstructed time + 50 ticks.

    ``holders`` lists (agent, ticks held, unobstructed time of the whole trip).
    """
    return [aid for aid, held, unobstructed in holders if held > 4 * unobstructed + 50]
