"""Hungarian task assignment (MODEL.md §6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.grid import Grid
from engine.types import Status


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
    travel, xs, ys = grid.travel_table(), grid.xs, grid.ys
    xoff, yoff = grid.width - 1, grid.height - 1
    targets = [(xs[task.pickup] + xoff, ys[task.pickup] + yoff, task.spawned) for task in tasks]
    cost = []
    for a in cands:
        # where and when a candidate is free: a carrier at its delivery, after its remaining route
        cell, free_at = (a.delivery, now + a.remaining) if a.status == Status.CARRY else (a.cell, now)
        x, y, est = xs[cell], ys[cell], travel[a.heading]
        row = []
        for px, py, spawned in targets:
            arrival = free_at + est[px - x][py - y]
            # exactly this expression: the algebraic equivalent rounds differently (§6)
            row.append(arrival - alpha * (arrival - spawned))
        cost.append(row)
    rows, cols = linear_sum_assignment(np.array(cost))
    return [(cands[r].agent, tasks[c].task) for r, c in zip(rows, cols)
            if cands[r].status == Status.IDLE]
