"""Task records and spawning (MODEL.md §2, §3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from karma_dmapf.engine.grid import Grid


@dataclass(slots=True)
class TaskRecord:
    """One pickup-and-delivery task as the coordinator books it."""

    id: int
    pickup: int  # cell
    delivery: int  # cell
    spawned: int
    agent: int | None = None
    assigned: int | None = None
    picked: int | None = None
    completed: int | None = None
    min_pickup: int = 0
    min_task: int = 0
    lost: bool = False

    def task_time(self, v1: bool = False) -> int:
        """Completed minus assigned (v2) or minus spawned (v1)."""
        return self.completed - (self.spawned if v1 else self.assigned)

    def service_time(self) -> int:
        """Completed minus picked up."""
        return self.completed - self.picked

    def delay(self) -> int:
        """Task time beyond the unobstructed pickup drive and delivery drive."""
        return self.task_time() - self.min_pickup - self.min_task


def spawn_agents(grid: Grid, n: int, rng: np.random.Generator, cap: int = 0,
                 area: frozenset[int] = frozenset()) -> list[tuple[int, int]]:
    """(cell, heading) of n agents: a free cell, then a heading, one agent after the other; on a
    map with enough home cells, a home cell. With a cap on the robots in an ``area`` (the shelf
    area, :mod:`engine.traffic.shelf_cap`), once ``cap`` robots stand in it the rest spawn outside it if
    they all fit there (else anywhere, as without a cap): a floor starts within its cap."""
    homes = grid.map.homes
    free = list(homes) if homes and n <= len(homes) else list(grid.spawn_cells)
    out = []
    inside = 0
    for k in range(n):
        if cap and inside == cap and n - k <= sum(1 for c in free if c not in area):
            free = [c for c in free if c not in area]
            cap = 0  # filtered once: nothing left to count
        if not free:
            raise ValueError("no free cell left to spawn an agent")
        idx = int(rng.choice(len(free)))
        cell = free.pop(idx)
        inside += cell in area
        heading = int(rng.choice([0, 1, 2, 3]))
        out.append((cell, heading))
    return out


def spawn_task(grid: Grid, blocked: set[int], rng: np.random.Generator) -> tuple[int, int] | None:
    """Pickup and delivery cells for a new task, or None (nothing drawn) when none fit.

    On the square (one station set) the delivery is drawn from the same candidates without the
    pickup; on a map with separate sets, from the delivery stations."""
    cands = [c for c in grid.pickup_cells if c not in blocked]
    if not cands:
        return None
    pickup = cands.pop(int(rng.choice(len(cands))))
    if grid.delivery_cells is not grid.pickup_cells:
        cands = [c for c in grid.delivery_cells if c not in blocked and c != pickup]
    if not cands:
        return None
    delivery = cands[int(rng.choice(len(cands)))]
    return pickup, delivery
