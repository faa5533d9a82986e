"""One agent's planning procedures over its view of the world (MODEL.md §9, §10.1, §10.2, §12).

Every function here reads a :class:`~engine.reservations.TrajectoryView` and returns routes or
costs; none of them changes anything. Counted A* calls are tallied on the :class:`Planner`.
"""

from __future__ import annotations

from karma_dmapf.engine.grid import STRIDE, Grid
from karma_dmapf.engine.reservations import Table, TrajectoryView
from karma_dmapf.engine.search import distances_to_goal, min_time, search_exact, search_fast
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.engine.types import INF, Action

#: Searches a wider parking ring may cost before the next one is tried.
WIDE_TRIES = 4
#: The route of a robot that waits a tick in its cell for the way ahead to clear.
WAITING = (Action.WAIT,)


def waypoint(grid: Grid, cell: int, heading: int, goal: int, horizon: int) -> int:
    """Where to plan to: the goal, or, when even an unobstructed route needs more than the
    horizon (a far goal on a large map: no search could reach it), a cell about half the horizon
    along that route. Robots then drive the far goal leg by leg; on the paper's grids every goal
    is within the horizon, so nothing changes there.

    The waypoint is the cell of that route whose distance to the goal is the nearest multiple of
    ``horizon // 8`` at or beyond the half-way point, so that it stays put while its robot drives
    towards it (and is shared by robots on the same road): planning to a cell needs that cell's
    table of distances, and a waypoint that moved with its robot needed a new one at every turn
    and every bid (thousands of tables on a crowded warehouse; docs/model.md, "Far goals").

    On one-way lanes a goal is planned to this way from half the horizon on: a robot held up in
    a corridor cannot make up the wait by a detour there, and a goal near the horizon left its
    search too little slack to find any route at all (most negotiations on a crowded MovingAI
    warehouse were then between two robots that both had none)."""
    d = distances_to_goal(grid, goal)[cell * 4 + heading]
    reach = horizon // 2 if grid.lanes == "one-way" else horizon
    if d <= reach:
        return goal
    stride = max(1, horizon // 8)
    keep = -(-(d - horizon // 2) // stride) * stride  # the distance left at the waypoint
    return partway(grid, cell, heading, goal, reach, d - keep)


def partway(grid: Grid, cell: int, heading: int, goal: int, within: int, steps: int) -> int:
    """The goal if an unobstructed route reaches it within ``within`` actions, else the cell
    that route (the first optimal one in action order) is at after ``steps`` actions."""
    dist = distances_to_goal(grid, goal)
    s = cell * 4 + heading
    if dist[s] <= within:
        return goal
    succ = grid.succ
    for _ in range(steps):
        d = dist[s]
        s = next(n for n in (succ[s * STRIDE + a] for a in grid.actions) if dist[n] == d - 1)
    return s >> 2


class Planner:
    """A robot's own A* with its call counter (the paper's "A* calls")."""

    def __init__(self, grid: Grid, horizon: int, max_iterations: int, exact: bool,
                 traffic: Traffic | None = None) -> None:
        traffic = traffic or Traffic(grid.lanes)  # none given: the paper's rules on the grid's lanes
        if traffic.lanes != grid.lanes:
            raise ValueError(f"the traffic rules drive {traffic.lanes} lanes, the grid is built {grid.lanes}")
        self.grid = grid
        # a path avoided in a table written into free cells only also bans the swaps with it
        # that the swap rule misses there (see Table.forbid_swaps; the paper's leaves them open)
        self.strict_swaps = traffic.strict_swaps
        self.reaches = traffic.parking_reaches
        self.partway = traffic.tries_partway  # see token_passing
        self.waits_in_lane = traffic.waits_in_lane  # see may_wait
        self.horizon = horizon
        self.max_iterations = max_iterations
        self.search = search_exact if exact else search_fast
        self.calls = 0
        self.target: int | None = None  # what the goals planned to lead to (see aim)
        self.waited = 0  # turns in a row that ended in a wait (one-way lanes, see may_wait)
        self._aimed: tuple[tuple | None, int | None] = (None, None)  # (cell, heading, target), its waypoint
        self._legs: dict[tuple[int, int, int, int], int] = {}  # (cell, heading, goal, leg) -> cell (_leg)
        # A search is a pure function of its pose, goal and table; a table is a pure function
        # of the trajectories in it. Within a tick the negotiation asks the same question
        # often (a hypothetical plan becomes the next round's plan when the planner yields),
        # so answers are memoised per tick. Every request still counts as a logical A* call.
        self._memo: dict[tuple, list[int] | None] = {}
        self._memo_tick = -1

    def aim(self, cell: int, heading: int, target: int | None) -> int | None:
        """The cell to plan to from a pose for a target (its :func:`waypoint`), and the target
        remembered for the routes to it (see :meth:`on_the_way`)."""
        self.target = target
        if target is None:
            return None
        # asked for each Turn and each Offer from the same pose: walking the distance table
        # each time showed in profiles of crowded warehouse runs (docs/benchmarks.md)
        if self._aimed[0] != (cell, heading, target):
            self._aimed = ((cell, heading, target), waypoint(self.grid, cell, heading, target, self.horizon))
        return self._aimed[1]

    def astar(self, start: int, heading: int, goal: int, table: Table) -> list[int] | None:
        """One counted A* call towards a goal on the way to the target (:meth:`on_the_way`)."""
        return self.on_the_way(start, heading, goal, self.parking_search(start, heading, goal, table))

    def parking_search(self, start: int, heading: int, goal: int, table: Table) -> list[int] | None:
        """One counted A* call, its route as the search gives it."""
        self.calls += 1
        return self.search(self.grid, start, heading, goal, table, self.horizon, self.max_iterations)

    def on_the_way(self, start: int, heading: int, goal: int, route: list[int] | None) -> list[int] | None:
        """A route to a cell on the way to the target (a waypoint, a shorter leg), or None where
        it rests past that cell farther from the target than it was there (one-way lanes).

        The search lets a route pass its goal and rest further on (the goal is reached, the
        route ends where nobody needs the cell). Past a waypoint where the way turns off and the
        turn was taken, that drove robots straight on along a one-way lane, a loop round a
        shelf block the wrong way; no route lets them queue or wait instead."""
        target = self.target
        if route is None or target is None or goal == target or self.grid.lanes != "one-way":
            return route
        dist, succ = distances_to_goal(self.grid, target), self.grid.succ
        s, there = start * 4 + heading, None
        for a in route:
            s = succ[s * STRIDE + a]
            if there is None and s >> 2 == goal:
                there = dist[s]
        return route if there is None or dist[s] <= there else None

    def _cached(self, view: TrajectoryView, key: tuple, build, start: int, heading: int, goal: int):
        if view.tick != self._memo_tick:
            self._memo.clear()
            self._memo_tick = view.tick
        self.calls += 1
        if key in self._memo:
            return self._memo[key]
        with build() as table:
            route = self.search(self.grid, start, heading, goal, table, self.horizon, self.max_iterations)
        route = self._memo[key] = self.on_the_way(start, heading, goal, route)
        return route

    # ------------------------------------------------------------------ building blocks
    def plan_around(self, view: TrajectoryView, me: int, goal: int, considered: list[int]) -> list[int] | None:
        """Shortest route to ``goal`` that avoids only the ``considered`` agents (list order)."""
        cell, heading = view.pose(me)
        trajs = view.trajectories
        # stopped robots are obstacles in every such table, and only ever join: their count keys them
        key = ("around", cell, heading, goal, self.target, len(view.ghosts),
               tuple((a, trajs[a].version) for a in considered))
        return self._cached(view, key, lambda: view.of_agents(considered, me), cell, heading, goal)

    def around_everyone(self, view: TrajectoryView, me: int, goal: int) -> list[int] | None:
        """Shortest route to ``goal`` around every other agent's committed trajectory."""
        cell, heading = view.pose(me)
        key = ("all", view.stamp, me, cell, heading, goal, self.target)
        return self._cached(view, key, lambda: view.excluding((me,)), cell, heading, goal)

    def parking(self, table: Table, cell: int, heading: int) -> list[int] | None:
        """Route to the nearest cell within ±2 that stays free for the whole table (§12); with
        wide parking, then within ±4 and ±8 (at most WIDE_TRIES searches per wider ring)."""
        occ = table.occ
        # ranked after filtering: only the candidates that may be searched need their travel
        free = [c for c in self.grid.parking_candidates(cell) if self._free_to_rest(occ, c)]
        for c in self._by_travel(cell, heading, free):
            route = self.parking_search(cell, heading, c, table)
            if route is not None:
                return route
        for inner, reach in zip(self.reaches, self.reaches[1:]):
            tries = 0
            ring = [c for c in self.grid.parking_candidates(cell, reach)
                    if self.grid.chebyshev(cell, c) > inner and self._free_to_rest(occ, c)]
            for c in self._by_travel(cell, heading, ring):
                route = self.parking_search(cell, heading, c, table)
                if route is not None:
                    return route
                tries += 1
                if tries == WIDE_TRIES:
                    break
        return None

    def _by_travel(self, cell: int, heading: int, candidates: list[int]) -> list[int]:
        """Parking candidates on one-way lanes by unobstructed travel, and for a busy robot by
        travel there and on to its target (the paper's ranking order breaks ties); as ranked
        elsewhere. On one-way lanes the cell one behind a robot is a whole loop round a shelf
        block away: ranked by distance on the floor, a robot stepping aside drove that loop,
        and came back to step aside again; ranked by travel alone, a robot at a crossing took
        the cell straight on past its turn (docs/warehouse.md, "Lanes", has the runs)."""
        if self.grid.lanes != "one-way":
            return candidates
        onward = None if self.target is None else distances_to_goal(self.grid, self.target)

        def travel(c: int) -> int:
            d = min_time(self.grid, cell, heading, c)
            if d < 0:
                return INF
            return d if onward is None else d + min(onward[c * 4:c * 4 + 4])

        return sorted(candidates, key=travel)

    def token_passing(self, view: TrajectoryView, me: int, goal: int, step_aside: bool) -> list[int] | None:
        """Route around everybody's committed trajectory; a busy agent may step aside (§9).

        With make_way (not the paper's), an agent that finds none to a goal more than half the
        horizon away first tries the cell half the horizon along its unobstructed route: a goal
        near the horizon leaves a search no room for a detour, and under token passing, which
        never asks a busy robot to give way, the stream of others' committed routes otherwise
        starves such a robot for good (lifelong runs on the Kiva map). The partial route is
        progress; the next turn plans on from there. (Nearer goals step aside as before: driving
        part-way into a dense little world blocks it.)

        On one-way lanes, a robot in a corridor also tries a quarter and an eighth of the
        horizon, whatever its goal: the robot ahead in the queue rests at the end of its route
        until its next turn, so the cell half the horizon ahead is taken, the next few are not.
        And a robot without a route waits where it is rather than step aside (see
        :meth:`may_wait`)."""
        cell, heading = view.pose(me)
        route = self.around_everyone(view, me, goal)
        if route is None and self.partway:
            leg = self.horizon // 2
            # nobody comes the other way along a corridor, so a robot that drives a short way
            # into one blocks only those behind it, who were going there too (on two-way floors
            # and on the open floor between corridors that is how head-on jams start)
            queue = cell in self.grid.lane_cells
            shortest = max(1, self.horizon // 8) if queue else leg
            tried = goal
            while route is None and leg >= shortest:
                near = self._leg(cell, heading, goal, leg)
                if near != tried:  # a robot turning round first has the same shortest legs
                    route = self.around_everyone(view, me, near)
                    tried = near
                elif not queue:
                    break
                leg //= 2
        if route is None and step_aside:
            with view.excluding((me,)) as table:
                waits = self.may_wait(table, cell, me in view.claims)
                route = list(WAITING) if waits else self.parking(table, cell, heading)
        return route

    def _leg(self, cell: int, heading: int, goal: int, leg: int) -> int:
        """:func:`partway` ``leg`` actions along the way, kept: a robot that waits in a queue
        asks for the same legs from the same pose turn after turn."""
        key = (cell, heading, goal, leg)
        near = self._legs.get(key)
        if near is None:
            if len(self._legs) >= 64:
                self._legs.clear()
            steps = leg
            near = partway(self.grid, cell, heading, goal, leg, steps)
            # A leg of turns alone ends where the robot stands, and a route there is no route at
            # all: a robot that faced the wrong way along a corridor held still for good, and the
            # queue behind it with it (seen on the MovingAI warehouse). The leg runs on to the
            # first cell the robot drives to.
            while near == cell != goal:
                steps += 1
                near = partway(self.grid, cell, heading, goal, leg, steps)
            self._legs[key] = near
        return near

    def may_wait(self, table: Table, cell: int, claimant: bool = False) -> bool:
        """Whether a busy robot without a route waits in its cell instead of stepping aside: on
        one-way lanes with make_way, while nobody's committed route needs the cell, for at most
        half a horizon of turns in a row. Every parking cell there is ahead along a one-way lane,
        and a robot whose way turns off at a crossing was carried past the turn and round a
        block of shelves again and again. The bound breaks a cycle of robots that each wait for
        the other's cell; a whole horizon kept crossings blocked for long enough that a crowded
        floor delivered less. On a full floor the step aside that ends the wait is what carries a
        turning robot past its turn; waiting longer, without bound or only for such robots,
        blocked the aisle behind them and left more stuck (docs/warehouse.md, "Lanes" and "What
        still limits the MovingAI warehouse", has the figures).

        A robot with the right of way (``claimant``, :mod:`engine.traffic.right_of_way`) waits a horizon
        longer: its claim clears the way within one, and stepping aside would give it up."""
        bound = self.horizon // 2 + (self.horizon if claimant else 0)
        return (self.waits_in_lane and self.waited < bound
                and self._free_to_rest(table.occ, cell))

    def _free_to_rest(self, occ, cell: int) -> bool:
        """Whether a robot may stand on a cell through the whole table: nobody's committed route
        needs it, and it is no junction of the lanes (the rule every search keeps for a rest)."""
        return cell not in self.grid.no_rest and max(occ[cell::self.grid.cells]) == -1

    def turn_ended(self, route) -> None:
        """Count the turns in a row that ended in a wait (:meth:`may_wait`)."""
        self.waited = self.waited + 1 if tuple(route) == WAITING else 0

    def prioritise(self, view: TrajectoryView, me: int, goal: int, considered: list[int],
                   conflicts: list[int], route_len: int, rng) -> int:
        """Eq. 1: the conflict that would cost ``me`` most to avoid; ties keep the shuffled order."""
        order = list(conflicts)
        if len(order) == 1:
            # One conflict is the top conflict whatever its hypothetical cost: the search is
            # counted (the paper's A* calls include it) but its answer would not be used.
            self.calls += 1
            return order[0]
        if rng is not None:
            rng.shuffle(order)
        best, best_cost = order[0], None
        for n, k in enumerate(order):
            hypo = self.plan_around(view, me, goal, considered + [k])
            if hypo is None:
                # nothing outranks an infinite cost (ties keep the earlier): the searches for the
                # rest could not change the choice, so they are counted, not run
                self.calls += len(order) - n - 1
                return k
            cost = len(hypo) - route_len
            if best_cost is None or cost > best_cost:
                best, best_cost = k, cost
        return best

    def cost_to_change(self, view: TrajectoryView, me: int, goal: int | None,
                       avoid_cells: tuple[int, ...] | list[int], without: tuple[int, ...]
                       ) -> tuple[int, list[int] | None]:
        """Δ and alternative of ``me`` avoiding a path (§10.2); ``without`` leaves agents out of R.
        An agent with a target but no route yet measures against its unobstructed route (fix #4);
        an idle one looks for a parking cell."""
        current = len(view.remaining(me))
        cell, heading = view.pose(me)
        if current == 0 and goal is not None:
            current = min_time(self.grid, cell, heading, goal)
        with view.excluding((me, *without)) as table:
            self._avoid(table, avoid_cells, me)
            alt = self.astar(cell, heading, goal, table) if goal is not None else self.parking(table, cell, heading)
        if alt is None:
            return INF, None
        return len(alt) - current, alt

    def _avoid(self, table: Table, cells, me: int) -> None:
        """Write a path to avoid into the free cells of ``table`` under ``me``'s id (§10.2)."""
        table.write_path(cells, me, only_free=True)
        if self.strict_swaps:
            table.forbid_swaps(self.grid, cells)

    def own_cost(self, view: TrajectoryView, me: int, goal: int, other: int, route_len: int) -> int:
        """Δ_i: what avoiding ``other``'s current path (around everyone) costs the planner."""
        if view.owns_all_cells(other):
            # The reference writes the other's path with the planner's own id into free cells
            # only; where every one of them already holds the other's id that changes nothing.
            alt = self.around_everyone(view, me, goal)
        else:
            with view.excluding((me,)) as table:
                self._avoid(table, view.cells_now(other), me)
                alt = self.astar(*view.pose(me), goal, table)
        return INF if alt is None else len(alt) - route_len
