"""The warehouse floor: a 4-connected grid of free cells and obstacles, by default the paper's
square whose outer ring is the border (MODEL.md §1), and the one rule of how an action moves
a robot on it.

Everything here is precomputed once per floor so that the planners only index lists.
"""

from __future__ import annotations

from functools import lru_cache

from karma_dmapf.engine.maps import Map, square
from karma_dmapf.engine.traffic.lanes import LANES, forbidden_moves, junctions, lane_cells
from karma_dmapf.engine.types import ACTION_CODES, ACTION_MODELS, DIRS, Action, turned

#: Entries per state in :attr:`Grid.succ`: one per action code of every model, so that a route's
#: codes index it directly whatever the model.
STRIDE = len(Action)


class Grid:
    """A W×H floor and how robots move on it (an action model of :data:`ACTION_MODELS`, a lane
    rule of :mod:`engine.traffic.lanes`); cells are ``x * H + y``, states ``cell * 4 + heading``;
    obstacles are never entered."""

    __slots__ = ("map", "actions", "codes", "four", "key", "width", "height", "size", "cells", "xs",
                 "ys", "blocked", "lanes", "against", "lane_cells", "no_rest", "fwd", "bwd", "succ", "_action_of",
                 "task_cells", "pickup_cells", "delivery_cells", "spawn_cells", "parking_ok", "parking_offsets",
                 "_travel")

    def __init__(self, floor: int | Map, actions: str = "rotate", lanes: str = "two-way") -> None:
        if isinstance(floor, int):
            if floor < 3:
                raise ValueError(f"grid side must be at least 3 (base size 1 plus the border), got {floor}")
            floor = square(floor)
        if actions not in ACTION_MODELS:
            raise ValueError(f"unknown action model {actions!r} (choose {' or '.join(ACTION_MODELS)})")
        if lanes not in LANES:
            raise ValueError(f"unknown lane rule {lanes!r} (choose {' or '.join(LANES)})")
        self.map = floor
        self.lanes = lanes
        self.actions = ACTION_MODELS[actions]
        self.codes = ACTION_CODES[actions]
        #: 4-connected moves: the searches use their kernels without turns.
        self.four = actions == "4-connected"
        # What every per-floor table and cache is keyed by (distances differ between the models
        # and the lane rules).
        self.key = (floor.digest + ("" if actions == "rotate" else f"+{actions}")
                    + ("" if lanes == "two-way" else f"+{lanes}"))
        w, h = self.width, self.height = floor.width, floor.height
        #: The side of the paper's square (None on other maps); only the paper's reports use it.
        self.size = w if w == h and not floor.blocked and floor.digest.startswith("square-") else None
        self.cells = w * h
        self.xs = [c // h for c in range(self.cells)]
        self.ys = [c % h for c in range(self.cells)]
        self.blocked = floor.blocked
        self._travel: list | None = None
        # fwd[c*4 + h]: the cell one step ahead, or -1 off the floor, into an obstacle or against
        # the lanes (the search kernels' copy of the forward part of :meth:`move`); bwd[c*4 + h]:
        # the cell a move along h comes from to end on c (-1: none), which on one-way lanes is
        # not the cell a move back would reach.
        blocked = floor.blocked
        #: the moves the lane rule forbids (codes cell * 4 + direction; :mod:`engine.traffic.lanes`)
        self.against = against = forbidden_moves(floor, lanes)
        #: the corridor cells driven one way (robots queue there; see engine.planning)
        self.lane_cells = lane_cells(floor, against)
        #: where no route may end (the lanes' junctions: a robot resting there blocks cross traffic)
        self.no_rest = junctions(floor, self.lane_cells)
        fwd = []
        for c in range(self.cells):
            x, y = self.xs[c], self.ys[c]
            for d, (dx, dy) in enumerate(DIRS):
                nx, ny = x + dx, y + dy
                n = nx * h + ny
                ok = 0 <= nx < w and 0 <= ny < h and n not in blocked and c not in blocked and c * 4 + d not in against
                fwd.append(n if ok else -1)
        self.fwd = fwd
        bwd = [-1] * len(fwd)
        for i, n in enumerate(fwd):
            if n >= 0:
                bwd[n * 4 + (i & 3)] = i >> 2
        self.bwd = bwd
        # succ[state*STRIDE + action]: the state after the action, tabulated from :meth:`move`
        # (an action of the other model stays put; the protocol never lets one in);
        # _action_of[(state, next state)]: the action of the model that leads there (a wait where
        # a blocked move would too).
        n_states = self.cells * 4
        self.succ = [s for s in range(n_states) for _ in range(STRIDE)]
        self._action_of: dict[int, int] = {}
        for s in range(n_states):
            for a in self.actions:
                c, hd = self.move(s >> 2, s & 3, a)
                nxt = c * 4 + hd
                self.succ[s * STRIDE + a] = nxt
                if (s >> 2) not in blocked:
                    self._action_of.setdefault(s * n_states + nxt, int(a))
        # Where tasks appear (on the square: never on the border ring), where robots spawn (home
        # cells while there are enough of them, MODEL.md §2 otherwise: every free cell).
        self.pickup_cells = list(floor.pickups)
        self.delivery_cells = self.pickup_cells if floor.deliveries == floor.pickups else list(floor.deliveries)
        self.task_cells = sorted(set(self.pickup_cells) | set(self.delivery_cells))
        self.spawn_cells = [c for c in range(self.cells) if c not in blocked]
        self.parking_ok = floor.parking
        self.parking_offsets = _offsets(2)

    # ------------------------------------------------------------------ the move rule
    def move(self, cell: int, heading: int, action: int) -> tuple[int, int]:
        """(cell, heading) after one action: turns turn, a forward move goes one cell along the
        heading, a 4-connected move one cell in its direction, and a move that would leave the
        floor, enter an obstacle or go against a one-way lane leaves the robot where it is
        (MODEL.md §2)."""
        if action == Action.FORWARD:
            ahead = self.fwd[cell * 4 + heading]
            return (cell if ahead < 0 else ahead), heading
        if action >= Action.MOVE_N:
            ahead = self.fwd[cell * 4 + action - Action.MOVE_N]
            return (cell if ahead < 0 else ahead), heading
        return cell, turned(heading, action)

    def action_between(self, cell: int, heading: int, next_cell: int, next_heading: int) -> int | None:
        """The action that moves a robot from one state to the next, or None if no action does."""
        n = self.cells * 4
        return self._action_of.get((cell * 4 + heading) * n + next_cell * 4 + next_heading)

    def replay(self, cell: int, heading: int, actions) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """States (cells, headings) visited by a route, start included."""
        succ = self.succ
        s = cell * 4 + heading
        cells, heads = [cell], [heading]
        for a in actions:
            s = succ[s * STRIDE + a]
            cells.append(s >> 2)
            heads.append(s & 3)
        return tuple(cells), tuple(heads)

    def route(self, cells, heads) -> list[int]:
        """Actions that lead through a list of (cell, heading) states."""
        n = self.cells * 4
        of = self._action_of
        prev = cells[0] * 4 + heads[0]
        out = []
        for c, h in zip(cells[1:], heads[1:]):
            s = c * 4 + h
            out.append(of[prev * n + s])
            prev = s
        return out

    # ------------------------------------------------------------------ geometry
    def cell(self, x: int, y: int) -> int:
        """Cell index of (x, y)."""
        return x * self.height + y

    def xy(self, cell: int) -> tuple[int, int]:
        """Coordinates of a cell index."""
        return self.xs[cell], self.ys[cell]

    def in_bounds(self, x: int, y: int) -> bool:
        """Whether (x, y) lies on the grid (free or not)."""
        return 0 <= x < self.width and 0 <= y < self.height

    def is_free(self, x: int, y: int) -> bool:
        """Whether (x, y) is a cell a robot may stand on."""
        return 0 <= x < self.width and 0 <= y < self.height and x * self.height + y not in self.blocked

    def is_border(self, cell: int) -> bool:
        """Whether a cell lies on the outer ring."""
        x, y = self.xs[cell], self.ys[cell]
        return x == 0 or y == 0 or x == self.width - 1 or y == self.height - 1

    def chebyshev(self, a: int, b: int) -> int:
        """The larger of the x and y distances between two cells."""
        return max(abs(self.xs[a] - self.xs[b]), abs(self.ys[a] - self.ys[b]))

    def manhattan(self, a: int, b: int) -> int:
        """Manhattan distance between two cells."""
        return abs(self.xs[a] - self.xs[b]) + abs(self.ys[a] - self.ys[b])

    def travel_table(self) -> list[list[list[int]]]:
        """:func:`travel_estimate` tabulated: ``[heading][dx + W - 1][dy + H - 1]`` (made once);
        4-connected robots turn for nothing, so theirs is the Manhattan distance."""
        if self._travel is None:
            xspan, yspan = range(-(self.width - 1), self.width), range(-(self.height - 1), self.height)
            if self.four:
                plain = [[abs(dx) + abs(dy) for dy in yspan] for dx in xspan]
                self._travel = [plain] * 4
            else:
                self._travel = [[[travel_estimate(dx, dy, h) for dy in yspan] for dx in xspan] for h in range(4)]
        return self._travel

    def parking_candidates(self, origin: int, reach: int = 2) -> list[int]:
        """Free cells within ±reach of origin (the paper's 2), in the ranking order of MODEL.md §12;
        on a map with parking cells (home cells) only those, unless none lies in range."""
        x0, y0, w, h, blocked = self.xs[origin], self.ys[origin], self.width, self.height, self.blocked
        offsets = self.parking_offsets if reach == 2 else _offsets(reach)
        out = [
            (x0 + dx) * h + (y0 + dy)
            for dx, dy in offsets
            if 0 <= x0 + dx < w and 0 <= y0 + dy < h and (x0 + dx) * h + (y0 + dy) not in blocked
        ]
        if self.parking_ok:
            preferred = [c for c in out if c in self.parking_ok]
            return preferred or out
        return out


@lru_cache(maxsize=8)
def _offsets(reach: int) -> tuple[tuple[int, int], ...]:
    # Parking candidates (MODEL.md §12): dx outer, dy inner, then a stable sort by squared
    # distance; the order is the same for every origin.
    offs = [(dx, dy) for dx in range(-reach, reach + 1) for dy in range(-reach, reach + 1) if (dx, dy) != (0, 0)]
    offs.sort(key=lambda d: d[0] * d[0] + d[1] * d[1])
    return tuple(offs)


@lru_cache(maxsize=32)
def grid_of(floor: int | Map, actions: str = "rotate", lanes: str = "two-way") -> Grid:
    """Shared, immutable grid for a side length (the paper's square) or a map, an action model
    and a lane rule."""
    return Grid(floor, actions, lanes)


def grid_for(config) -> Grid:
    """The grid of a run's configuration (its map or the paper's square, action model and lanes)."""
    return grid_of(config.floor, config.actions, config.lanes)


def travel_estimate(dx: int, dy: int, heading: int) -> int:
    """Assignment travel estimate of MODEL.md §6 over an offset (dx, dy): the Manhattan distance
    plus the quarter turns from the heading to the first move's (along the longer axis, y on a
    tie); 0 for no offset."""
    if dx == 0 and dy == 0:
        return 0
    first = ((1 if dx > 0 else -1), 0) if abs(dx) > abs(dy) else (0, (1 if dy > 0 else -1))
    diff = abs(heading - DIRS.index(first))
    return abs(dx) + abs(dy) + min(diff, 4 - diff)
