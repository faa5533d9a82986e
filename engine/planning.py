"""One agent's planning procedures over its view of the world (MODEL.md §9, §10.1, §10.2, §12).

Every function here reads a :class:`~engine.reservations.TrajectoryView` and returns routes or
costs; none of them changes anything. Counted A* calls are tallied on the :class:`Planner`.
"""

from __future__ import annotations

from engine.astar import min_time, search_exact, search_fast
from engine.grid import Grid
from engine.reservations import TrajectoryView, write_path
from engine.types import INF


class Planner:
    """A robot's own A* with its call counter (the paper's "A* calls")."""

    def __init__(self, grid: Grid, horizon: int, max_iterations: int, exact: bool) -> None:
        self.grid = grid
        self.horizon = horizon
        self.max_iterations = max_iterations
        self.search = search_exact if exact else search_fast
        self.calls = 0

    def astar(self, start: int, heading: int, goal: int, occ: list[int]) -> list[int] | None:
        """One counted A* call."""
        self.calls += 1
        return self.search(self.grid, start, heading, goal, occ, self.horizon, self.max_iterations)

    # ------------------------------------------------------------------ building blocks
    def plan_around(self, view: TrajectoryView, me: int, goal: int, considered: list[int]) -> list[int] | None:
        """Shortest route to ``goal`` that avoids only the ``considered`` agents (list order)."""
        return self.astar(view.cell(me), view.heading(me), goal, view.table_of(considered))

    def parking(self, occ: list[int], cell: int, heading: int) -> list[int] | None:
        """Route to the nearest cell within ±2 that stays free for the whole table (§12)."""
        n = self.grid.cells
        for c in self.grid.parking_candidates(cell):
            if max(occ[c::n]) == -1:
                route = self.astar(cell, heading, c, occ)
                if route is not None:
                    return route
        return None

    def token_passing(self, view: TrajectoryView, me: int, goal: int, step_aside: bool) -> list[int] | None:
        """Route around everybody's committed trajectory; a busy agent may step aside (§9)."""
        occ = view.table_excluding((me,))
        cell, heading = view.cell(me), view.heading(me)
        route = self.astar(cell, heading, goal, occ)
        if route is None and step_aside:
            route = self.parking(occ, cell, heading)
        return route

    def prioritise(self, view: TrajectoryView, me: int, goal: int, considered: list[int],
                   conflicts: list[int], route_len: int, rng) -> int:
        """Eq. 1: the conflict that would cost ``me`` most to avoid; ties keep the shuffled order."""
        order = list(conflicts)
        if rng is not None and len(order) > 1:
            rng.shuffle(order)
        best, best_cost = order[0], None
        for k in order:
            hypo = self.plan_around(view, me, goal, considered + [k])
            cost = float("inf") if hypo is None else len(hypo) - route_len
            if best_cost is None or cost > best_cost:
                best, best_cost = k, cost
        return best

    def cost_to_change(self, view: TrajectoryView, me: int, goal: int | None,
                       avoid_cells: tuple[int, ...] | list[int], without: tuple[int, ...],
                       fix_unplanned: bool, idle_infeasible: bool) -> tuple[int, list[int] | None]:
        """Δ and alternative of ``me`` avoiding a path (§10.2); ``without`` leaves agents out of R."""
        current = len(view.remaining(me))
        cell, heading = view.cell(me), view.heading(me)
        if fix_unplanned and current == 0 and goal is not None:
            current = min_time(self.grid, cell, heading, goal)
        occ = view.table_excluding((me, *without))
        write_path(occ, self.grid.cells, view.depth, avoid_cells, me, only_free=True)
        if goal is not None:
            alt = self.astar(cell, heading, goal, occ)
        else:
            alt = self.parking(occ, cell, heading)
            if idle_infeasible:
                return INF, alt
        if alt is None:
            return INF, None
        return len(alt) - current, alt

    def own_cost(self, view: TrajectoryView, me: int, goal: int, other: int, route_len: int) -> int:
        """Δ_i: what avoiding ``other``'s current path (around everyone) costs the planner."""
        occ = view.table_excluding((me,))
        # The reference writes the other's path with the planner's own id, into free cells only.
        write_path(occ, self.grid.cells, view.depth, view.cells_now(other), me, only_free=True)
        alt = self.astar(view.cell(me), view.heading(me), goal, occ)
        return INF if alt is None else len(alt) - route_len
