"""Hungarian task assignment (MODEL.md §6)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.types import Status


@dataclass(frozen=True, slots=True)
class Candidate:
    """An agent that is idle or carrying ("available soon"), as the coordinator sees it."""

    agent: int
    status: int
    cell: int
    heading: int
    remaining: int  # actions left on its route
    delivery: int | None  # its task's delivery cell when carrying


@dataclass(frozen=True, slots=True)
class OpenTask:
    """An unassigned task."""

    task: int
    pickup: int
    spawned: int


def assign(grid: Grid, candidates: list[Candidate], tasks: list[OpenTask], now: int,
           alpha: float, rng: np.random.Generator | None) -> list[tuple[int, int]]:
    """Matched (agent, task) pairs for idle agents; a task matched to a carrier stays open."""
    if not candidates or not tasks:
        return []
    from scipy.optimize import linear_sum_assignment  # only here: importing scipy.optimize is slow

    cands = list(candidates)
    if rng is not None:
        rng.shuffle(cands)
    xs, ys = grid.xs, grid.ys
    # where and when a candidate is free: a carrier at its delivery, after its remaining route
    free = [(a.delivery, now + a.remaining) if a.status == Status.CARRY else (a.cell, now) for a in cands]
    x = np.array([xs[cell] for cell, _ in free], np.int64)[:, None]
    y = np.array([ys[cell] for cell, _ in free], np.int64)[:, None]
    heading = np.array([a.heading for a in cands], np.int64)[:, None]
    free_at = np.array([t for _, t in free], np.int64)[:, None]
    px = np.array([xs[task.pickup] for task in tasks], np.int64)[None, :] + (grid.width - 1)
    py = np.array([ys[task.pickup] for task in tasks], np.int64)[None, :] + (grid.height - 1)
    spawned = np.array([task.spawned for task in tasks], np.int64)[None, :]
    arrival = free_at + _travel_array(grid)[heading, px - x, py - y]
    # exactly this expression, element by element as in Python floats: the algebraic
    # equivalent rounds differently (§6)
    cost = arrival - alpha * (arrival - spawned)
    rows, cols = linear_sum_assignment(cost)
    return [(cands[r].agent, tasks[c].task) for r, c in zip(rows, cols)
            if cands[r].status == Status.IDLE]


@lru_cache(maxsize=8)
def _travel_array(grid: Grid) -> np.ndarray:
    """The grid's travel estimates (:meth:`Grid.travel_table`) as one array [heading, dx, dy]."""
    return np.array(grid.travel_table(), np.int64)
