"""Maps as data: the floor's free cells and obstacles, where tasks appear and where robots live.

Two standard formats are read (``maps/README.md`` has both): MovingAI ``.map`` files and RHCR
grids. Coordinates: x is the column, y counts rows upwards from the bottom row, so a map is
drawn the way its file reads (north, +y, is up) and cells are ``x * height + y`` as on the
paper's square.

Stations (the cells tasks are drawn from) and homes (where robots spawn and park):

- RHCR grids: pickups at the endpoints ``e`` (beside the shelves), deliveries at the home cells
  ``r`` (the stations at the sides); robots spawn on home cells while there are enough of them.
- MovingAI maps: pickups and deliveries at the free cells beside a shelf (an obstacle that is
  on the map's outermost rows and columns); no home cells.

Parking: an idle robot that must make way (MODEL.md §12) parks on a cell off the aisles if one
lies in its parking range — on an RHCR grid the home cells and endpoints — and anywhere free
otherwise (MovingAI maps mark no such cells: there their aisles are the cells beside shelves).
- The paper's square (no file): every cell off the border ring is a station.

Free cells that cannot reach the stations (a sealed pocket of a MovingAI map: its floor is its
largest connected part) are counted as obstacles, since a robot spawned there could never work;
stations a file names (RHCR) that cannot reach each other are an error.
"""

from __future__ import annotations

import hashlib
from collections import deque
from dataclasses import dataclass, replace
from functools import lru_cache
from importlib import resources

#: Maps shipped with the project (the ``maps`` data package), by name.
BUILTIN = {"kiva": "kiva.map", "warehouse-10-20-10-2-1": "warehouse-10-20-10-2-1.map"}

_MOVINGAI_FREE = frozenset(".G")
_MOVINGAI_BLOCKED = frozenset("@OTW")
_RHCR = frozenset(".@er")
#: The largest map side accepted (a 1000×1000 floor already has a million cells).
MAX_SIDE = 1000


class MapError(ValueError):
    """A map that cannot be a warehouse floor; the message is one line naming the problem."""


@dataclass(frozen=True, eq=False)
class Map:
    """One floor: its size, obstacles, station sets and home cells (all as cell indices)."""

    name: str
    width: int
    height: int
    blocked: frozenset[int]
    pickups: tuple[int, ...]
    deliveries: tuple[int, ...]
    homes: tuple[int, ...] = ()
    #: Where idle robots may park (empty: anywhere). See :func:`parking_cells`.
    parking: frozenset[int] = frozenset()
    digest: str = ""

    @property
    def free(self) -> int:
        """Number of free cells."""
        return self.width * self.height - len(self.blocked)

    def cell(self, x: int, y: int) -> int:
        """Cell index of (x, y)."""
        return x * self.height + y


def square(size: int) -> Map:
    """The paper's world: a size×size floor without obstacles whose outer ring is the border."""
    interior = tuple(x * size + y for x in range(1, size - 1) for y in range(1, size - 1))
    return Map(f"square {size}x{size}", size, size, frozenset(), interior, interior, digest=f"square-{size}")


def parse(text: str, name: str = "map") -> Map:
    """A map from the text of a MovingAI ``.map`` file or an RHCR grid (told apart by the first line)."""
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MapError(f"{name}: the map is empty")
    head = lines[0].strip()
    if head.startswith("type"):
        rows = _movingai_rows(lines, name)
        kinds = {".": "free", "G": "free"}
        legal = _MOVINGAI_FREE | _MOVINGAI_BLOCKED
    elif "," in head:
        rows = _rhcr_rows(lines, name)
        kinds = {".": "free", "e": "endpoint", "r": "home"}
        legal = _RHCR
    else:
        raise MapError(f"{name}: neither a MovingAI map ('type octile' first) nor an RHCR grid ('rows,cols' first)")
    height, width = len(rows), len(rows[0])
    cells: dict[int, str] = {}
    for r, row in enumerate(rows):
        for x, ch in enumerate(row):
            if ch not in legal:
                raise MapError(f"{name}: unknown character {ch!r} in row {r + 1}, column {x + 1}")
            cells[x * height + (height - 1 - r)] = kinds.get(ch, "blocked")
    free = [c for c, k in cells.items() if k != "blocked"]
    if not free:
        raise MapError(f"{name}: the map has no free cell")
    pickups, deliveries, homes, reach = _stations(cells, free, width, height, legal is _RHCR, name)
    blocked = frozenset(c for c in cells if c not in reach)
    digest = hashlib.sha256(("\n".join(rows) + f"|{width}x{height}").encode()).hexdigest()[:16]
    # Off the aisles: an RHCR grid's home cells and endpoints (dead ends beside the shelves).
    parking = frozenset(homes) | frozenset(pickups) if homes else frozenset()
    return Map(name, width, height, blocked, tuple(pickups), tuple(deliveries), tuple(homes), parking, digest)


def _stations(cells: dict[int, str], free: list[int], width: int, height: int, rhcr: bool, name: str):
    """(pickups, deliveries, homes, the cells of the floor that can reach them)."""
    if rhcr:
        pickups = sorted(c for c, k in cells.items() if k == "endpoint")
        deliveries = homes = sorted(c for c, k in cells.items() if k == "home")
        if not pickups or not deliveries:
            raise MapError(f"{name}: an RHCR grid needs endpoints 'e' and home cells 'r' "
                           f"(found {len(pickups)} and {len(deliveries)})")
        reach = _component(pickups[0], set(free), width, height)
    else:
        walls = _outer_wall(cells, width, height)
        shelf = {c for c, k in cells.items() if k == "blocked" and c not in walls}
        pickups = sorted(c for c in free if any(n in shelf for n in around(c, width, height)))
        if not pickups:
            raise MapError(f"{name}: no free cell lies beside a shelf, so there is nowhere to pick up or deliver")
        homes = []
        # stations derived from the shelves: the floor is the largest connected part
        reach, rest = set(), set(free)
        while rest:
            part = _component(next(iter(rest)), rest, width, height)
            rest -= part
            reach = max(reach, part, key=len)
        pickups = deliveries = [c for c in pickups if c in reach]
    cut = [c for c in (*pickups, *deliveries) if c not in reach]
    if cut:
        x, y = cut[0] // height, cut[0] % height
        raise MapError(f"{name}: {len(set(cut))} station(s) cannot reach the others, e.g. the one at x={x}, "
                       f"row {height - y} (the map is split)")
    return pickups, deliveries, homes, reach


def _movingai_rows(lines: list[str], name: str) -> list[str]:
    fields: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].strip() != "map":
        parts = lines[k].split()
        if len(parts) != 2 or parts[0] not in ("type", "height", "width"):
            raise MapError(f"{name}: line {k + 1} of the header is {lines[k].strip()[:40]!r}, "
                           "expected 'type', 'height', 'width' and 'map'")
        fields[parts[0]] = parts[1]
        k += 1
    if k == len(lines) or not {"height", "width"} <= set(fields):
        raise MapError(f"{name}: the header needs 'height H', 'width W' and a 'map' line")
    height, width = _dimension(fields["height"], "height", name), _dimension(fields["width"], "width", name)
    return _rows(lines[k + 1:], width, height, name, k + 2)


def _rhcr_rows(lines: list[str], name: str) -> list[str]:
    try:
        rows_s, cols_s = lines[0].split(",")
    except ValueError:
        raise MapError(f"{name}: the first line must be 'rows,cols', got {lines[0].strip()[:40]!r}") from None
    height, width = _dimension(rows_s, "rows", name), _dimension(cols_s, "cols", name)
    if len(lines) < 4:
        raise MapError(f"{name}: an RHCR grid has three count lines after 'rows,cols', then the rows")
    for k in (1, 2, 3):
        if not lines[k].strip().isdigit():
            raise MapError(f"{name}: line {k + 1} must be a count, got {lines[k].strip()[:40]!r}")
    return _rows(lines[4:], width, height, name, 5)


def _dimension(s: str, what: str, name: str) -> int:
    s = s.strip()
    if not s.isdigit() or not 1 <= int(s) <= MAX_SIDE:
        raise MapError(f"{name}: {what} must be a whole number from 1 to {MAX_SIDE}, got {s[:20]!r}")
    return int(s)


def _rows(rows: list[str], width: int, height: int, name: str, first_line: int) -> list[str]:
    rows = [r.rstrip("\r\n") for r in rows]
    if len(rows) != height:
        raise MapError(f"{name}: the header says {height} rows, the map has {len(rows)}")
    for k, r in enumerate(rows):
        if len(r) != width:
            raise MapError(f"{name}: line {first_line + k} has {len(r)} cells, the header says {width}")
    return rows


def around(c: int, width: int, height: int):
    """The four neighbours of a cell that lie on the map."""
    x, y = divmod(c, height)
    if x > 0:
        yield c - height
    if x < width - 1:
        yield c + height
    if y > 0:
        yield c - 1
    if y < height - 1:
        yield c + 1


def _component(start: int, free: set[int], width: int, height: int) -> set[int]:
    seen, queue = {start}, deque([start])
    while queue:
        c = queue.popleft()
        for n in around(c, width, height):
            if n in free and n not in seen:
                seen.add(n)
                queue.append(n)
    return seen


def on_outer_edge(c: int, width: int, height: int) -> bool:
    """Whether a cell lies on the map's outermost rows and columns."""
    return c // height in (0, width - 1) or c % height in (0, height - 1)


def _outer_wall(cells: dict[int, str], width: int, height: int) -> set[int]:
    """Obstacles on the map's outermost rows and columns: the outer wall, not a shelf."""
    return {c for c, k in cells.items() if k == "blocked" and on_outer_edge(c, width, height)}


@lru_cache(maxsize=16)
def resolve(spec: str) -> Map:
    """The map a configuration names: '' (none: the caller's square), a built-in name, or map text."""
    if spec in BUILTIN:
        text = resources.files("karma_dmapf.maps").joinpath(BUILTIN[spec]).read_text(encoding="utf-8")
        return parse(text, spec)
    if "\n" not in spec:
        raise MapError(f"unknown map {spec!r} (built in: {', '.join(BUILTIN)}; or give a map file)")
    floor = parse(spec, "map")
    return replace(floor, name=f"{floor.width}x{floor.height} map {floor.digest[:8]}")
