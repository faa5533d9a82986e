"""A cap on the shelf area: at most N robots among the shelves, the rest wait outside
(README, "A cap on the shelf area").

Negotiation and the right of way share out the room on a floor; they cannot make room where
there is none. On the MovingAI warehouse every station is beside a shelf, so every robot with a
task drives the aisles between them, one cell wide: with 1 000 robots 940 of them stood in its
shelf area (35 % of its cells), more than half without a route in any tick, and robots waiting
to turn into a full connector were carried past the turn again and again, round a block of
shelves, some for hundreds of ticks (README, "Known limits"). An AGV fleet manager meters such
an area: a robot is sent in only while the area holds fewer than its capacity.

With ``shelf_cap`` N, the coordinator hands a task (or, in lifelong runs, a goal) to an idle robot
outside the shelf area only while fewer than N robots are *in* it, a robot counting as in it from
the moment it has a task until it is idle again outside it. Robots already in the area always
get work (sending them out would drive them through the aisles). Those outside wait where they
are, making way as every idle robot does; the nearest to the area go in first (ties: the lower
id). The shelf area is every free cell with a shelf among its eight neighbours (a shelf: an
obstacle off the map's outermost rows and columns): the aisles, their crossings and the cells
in front of the shelf blocks' ends. A floor without shelves (the paper's square) has no shelf
area and the cap changes nothing there.
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache

from engine.maps import Map


@lru_cache(maxsize=16)
def shelf_area(floor: Map) -> frozenset[int]:
    """The free cells with a shelf among their eight neighbours."""
    w, h, blocked = floor.width, floor.height, floor.blocked
    shelves = {c for c in blocked if 0 < c // h < w - 1 and 0 < c % h < h - 1}
    out = set()
    for c in shelves:
        x, y = divmod(c, h)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                nx, ny = x + dx, y + dy
                n = nx * h + ny
                if 0 <= nx < w and 0 <= ny < h and n not in blocked:
                    out.add(n)
    return frozenset(out)


@lru_cache(maxsize=16)
def steps_to_area(floor: Map) -> dict[int, int]:
    """Each free cell's distance (moves between free neighbours) to the nearest cell of the shelf area."""
    area = shelf_area(floor)
    w, h, blocked = floor.width, floor.height, floor.blocked
    dist = dict.fromkeys(area, 0)
    queue = deque(area)
    while queue:
        c = queue.popleft()
        x, y = divmod(c, h)
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            n = nx * h + ny
            if 0 <= nx < w and 0 <= ny < h and n not in blocked and n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    return dist


def may_work(floor: Map, cap: int, idle: list[tuple[int, int]], busy: list[tuple[int, int]]) -> set[int]:
    """The idle robots that may get work under a cap of ``cap`` robots in the shelf area (0: no cap).
    ``idle`` and ``busy``: (robot, cell) of the idle robots and of those with a task."""
    area = shelf_area(floor)
    inside = {a for a, c in idle if c in area}
    if cap <= 0 or not area:
        return {a for a, _ in idle}
    room = cap - len(inside) - len(busy)
    if room <= 0:
        return inside
    near = steps_to_area(floor)
    outside = sorted((near.get(c, len(near)), a) for a, c in idle if c not in area)
    return inside | {a for _, a in outside[:room]}
