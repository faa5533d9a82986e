"""Traffic rules of a floor: which moves between neighbouring cells are allowed.

``two-way`` (the default, the paper's): every move between free neighbours.

``one-way``: every corridor one cell wide is driven in one direction only. Two robots that meet
head-on in such a corridor can only pass if one backs out of it, and a pairwise negotiation
over a bounded horizon rarely finds that when the corridor is long and others queue behind:
on the MovingAI warehouse (aisles one cell wide between shelves) that is where robots stalled
for good (docs/warehouse.md, "Lanes"). A corridor cell is a free cell whose two neighbours across the
corridor are both obstacles or off the floor; a move along a corridor is one-way when it
leaves or enters a corridor cell. Neighbouring corridors alternate: the k-th row (from the
bottom) that holds a horizontal corridor cell is driven east when k is even and west when odd,
the k-th such column north when k is even and south when odd. Open floor stays two-way.

The rule is then repaired until every free cell reaches every other (a dead end, or a corridor
whose only way out runs against it, would trap a robot): while the floor falls apart into more
than one strongly connected part, every forbidden move between two parts is allowed again.
Each round joins every part to a neighbour, so the repair ends, and on a connected floor it
ends strongly connected.

No route rests on a junction of the lanes (:func:`junctions`: where a corridor meets cross
traffic), so that queues wait off the crossings. The planner drives one-way floors in shorter
legs (:mod:`engine.planning`): a goal beyond half
the horizon is planned to through a waypoint; with make_way a robot that finds no route tries
a quarter and an eighth of the horizon along its way when it stands in a corridor (its
:func:`lane_cells`), then waits where it is while nobody needs its cell (half a horizon of turns
at most), and only then steps aside, to the parking cell it can drive to soonest.
"""

from __future__ import annotations

from typing import Literal

from karma_dmapf.engine.maps import Map
from karma_dmapf.engine.types import DIRS

LaneRule = Literal["two-way", "one-way"]
LANES: tuple[str, ...] = ("two-way", "one-way")


def forbidden_moves(floor: Map, rule: str) -> frozenset[int]:
    """The moves a lane rule forbids, as codes ``cell * 4 + direction`` (DIRS order)."""
    if rule not in LANES:
        raise ValueError(f"unknown lane rule {rule!r} (choose {' or '.join(LANES)})")
    if rule == "two-way":
        return frozenset()
    w, h, blocked = floor.width, floor.height, floor.blocked
    ahead = _ahead(floor)
    cells = [c for c in range(w * h) if c not in blocked]
    across_x, across_y = _corridors(cells, ahead)
    row_rank = {y: k for k, y in enumerate(sorted({c % h for c in across_x}))}
    col_rank = {x: k for k, x in enumerate(sorted({c // h for c in across_y}))}
    banned = set()
    for c in cells:
        x, y = divmod(c, h)
        for d, (dx, dy) in enumerate(DIRS):
            n = ahead(c, d)
            if n < 0:
                continue
            if dy == 0 and (c in across_x or n in across_x):
                along = 1 if row_rank[y] % 2 == 0 else 3  # east on even rows, west on odd ones
            elif dx == 0 and (c in across_y or n in across_y):
                along = 0 if col_rank[x] % 2 == 0 else 2  # north on even columns, south on odd ones
            else:
                continue
            if d != along:
                banned.add(c * 4 + d)
    _repair(cells, banned, ahead)
    return frozenset(banned)


def lane_cells(floor: Map, banned: frozenset[int]) -> frozenset[int]:
    """The corridor cells a lane rule drives one way (those with a move out of them banned)."""
    if not banned:
        return frozenset()
    w, h, blocked = floor.width, floor.height, floor.blocked
    cells = [c for c in range(w * h) if c not in blocked]
    across_x, across_y = _corridors(cells, _ahead(floor))
    return frozenset(c for c in across_x | across_y if any(c * 4 + d in banned for d in range(4)))


def junctions(floor: Map, lanes: frozenset[int]) -> frozenset[int]:
    """The cells where a one-way corridor meets other traffic: free cells outside the corridors
    next to a corridor cell (crossings of an aisle with a cross aisle, an aisle's mouth on the
    open floor). No route rests on them (:mod:`engine.search`): a robot that waited on a crossing
    for the queue ahead blocked the cross traffic, whose queues blocked others in turn, until
    whole blocks of aisles stood still (docs/warehouse.md, "Lanes")."""
    if not lanes:
        return frozenset()
    ahead = _ahead(floor)
    cells = [c for c in range(floor.width * floor.height) if c not in floor.blocked]
    across_x, across_y = _corridors(cells, ahead)
    corridor = across_x | across_y
    return frozenset(n for c in lanes for d in range(4) if (n := ahead(c, d)) >= 0 and n not in corridor)


def _ahead(floor: Map):
    w, h, blocked = floor.width, floor.height, floor.blocked

    def ahead(c: int, d: int) -> int:
        """The free cell next to c along d, or -1."""
        nx, ny = c // h + DIRS[d][0], c % h + DIRS[d][1]
        return nx * h + ny if 0 <= nx < w and 0 <= ny < h and nx * h + ny not in blocked else -1

    return ahead


def _corridors(cells: list[int], ahead) -> tuple[set[int], set[int]]:
    """Corridor cells one cell wide: those running east-west, those running north-south."""
    across_x = {c for c in cells if ahead(c, 0) < 0 and ahead(c, 2) < 0}
    across_y = {c for c in cells if ahead(c, 1) < 0 and ahead(c, 3) < 0}
    return across_x, across_y


def _repair(cells: list[int], banned: set[int], ahead) -> None:
    """Allow forbidden moves between strongly connected parts until the floor is one part."""
    while True:
        part = _parts(cells, lambda c: [n for d in range(4) if c * 4 + d not in banned and (n := ahead(c, d)) >= 0])
        joins = [code for code in banned if part[code >> 2] != part[ahead(code >> 2, code & 3)]]
        if not joins:
            return
        banned.difference_update(joins)


def _parts(cells: list[int], succ) -> dict[int, int]:
    """Strongly connected parts (Tarjan's algorithm, iterative): cell -> part number."""
    index: dict[int, int] = {}
    low: dict[int, int] = {}
    part: dict[int, int] = {}
    stack: list[int] = []
    on_stack: set[int] = set()
    counter = parts = 0
    for root in cells:
        if root in index:
            continue
        work = [(root, iter(succ(root)))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            c, it = work[-1]
            advanced = False
            for n in it:
                if n not in index:
                    index[n] = low[n] = counter
                    counter += 1
                    stack.append(n)
                    on_stack.add(n)
                    work.append((n, iter(succ(n))))
                    advanced = True
                    break
                if n in on_stack:
                    low[c] = min(low[c], index[n])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[c])
            if low[c] == index[c]:
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    part[m] = parts
                    if m == c:
                        break
                parts += 1
    return part
