"""Hungarian task assignment (MODEL.md §6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from engine.grid import Grid, travel_estimate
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
    cands = list(candidates)
    if rng is not None:
        rng.shuffle(cands)
    cost = np.zeros((len(cands), len(tasks)))
    for i, a in enumerate(cands):
        if a.status == Status.CARRY:
            cell, t0 = a.delivery, now + a.remaining
        else:
            cell, t0 = a.cell, now
        row = cost[i]
        for j, task in enumerate(tasks):
            arrival = t0 + travel_estimate(grid, cell, a.heading, task.pickup)
            wait = arrival - task.spawned
            # exactly this expression: the algebraic equivalent rounds differently (§6)
            row[j] = arrival - alpha * wait
    rows, cols = linear_sum_assignment(cost)
    return [(cands[r].agent, tasks[c].task) for r, c in zip(rows, cols)
            if cands[r].status == Status.IDLE]
