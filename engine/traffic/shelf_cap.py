"""A cap on the shelf area: at most N robots among the shelves, the rest wait outside.

Negotiation and the right of way share out the room on a floor; they cannot make room where
there is none. On the MovingAI warehouse every station is beside a shelf, so every robot with a
task drives the aisles between them, one cell wide: at high density the shelf area filled, and
robots waiting to turn into a full connector were carried past the turn again and again, round
a block of shelves. An AGV fleet manager meters such an area: a robot is sent in only while the
area holds fewer than its capacity. The measurements: docs/warehouse.md, "A cap on the shelf area".

With ``shelf_cap`` N, the coordinator hands a task (or, in lifelong runs, a goal) to an idle robot
outside the shelf area only while fewer than N robots are *in* it, a robot counting as in it from
the moment it has a task until it is idle again outside it. Robots already in the area always
get work (sending them out would drive them through the aisles). Those outside wait where they
are, making way as every idle robot does; the nearest to the area go in first (ties: the lower
id). The shelf area (:func:`shelf_area`) is every free cell with a shelf among its
eight neighbours: the aisles, their crossings and the cells in front of the shelf blocks' ends.
A floor without shelves (the paper's square) has no shelf area and the cap changes nothing there.
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache

from karma_dmapf.engine.maps import Map, around, on_outer_edge


def may_work(floor: Map, cap: int, idle: list[tuple[int, int]], busy: list[tuple[int, int]]) -> set[int]:
    """The idle robots that may get work under a cap of ``cap`` robots in the shelf area (0: no cap).
    ``idle`` and ``busy``: (robot, cell) of the idle robots and of those with a task."""
    area = shelf_area(floor)
    if cap <= 0 or not area:
        return {a for a, _ in idle}
    inside = {a for a, c in idle if c in area}
    room = cap - len(inside) - len(busy)
    if room <= 0:
        return inside
    near = steps_to_shelf_area(floor)
    outside = sorted((near.get(c, len(near)), a) for a, c in idle if c not in area)
    return inside | {a for _, a in outside[:room]}


@lru_cache(maxsize=16)
def shelf_area(floor: Map) -> frozenset[int]:
    """The free cells with a shelf (an obstacle off the outer wall) among their eight neighbours:
    the aisles, their crossings and the cells in front of the shelf blocks' ends (empty on the
    paper's square)."""
    w, h, blocked = floor.width, floor.height, floor.blocked
    out = set()
    for c in blocked:
        if on_outer_edge(c, w, h):
            continue
        x, y = divmod(c, h)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                n = (x + dx) * h + y + dy
                if 0 <= x + dx < w and 0 <= y + dy < h and n not in blocked:
                    out.add(n)
    return frozenset(out)


@lru_cache(maxsize=16)
def steps_to_shelf_area(floor: Map) -> dict[int, int]:
    """Each free cell's distance (moves between free neighbours) to the nearest cell of the shelf area."""
    w, h, blocked = floor.width, floor.height, floor.blocked
    area = shelf_area(floor)
    dist = dict.fromkeys(area, 0)
    queue = deque(area)
    while queue:
        c = queue.popleft()
        for n in around(c, w, h):
            if n not in blocked and n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    return dist
