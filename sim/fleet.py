"""The embedding API: drive a fleet step by step from someone else's simulator.

Positions and goals go in, one action per robot comes out; the negotiation, the Karma and the
reservations stay inside, in the very brains the simulator and the processes run (lifelong
MAPF, with the goals supplied from outside)::

    fleet = Fleet("kiva", starts=[(1, 31), (2, 31)], policy="karma", seed=0)
    while running:
        actions = fleet.step(goals)          # goals: one (x, y) per robot, the host's current ones
        host.apply([fleet.move(k, a) for k, a in enumerate(actions)])

Coordinates are the project's (x the column, y counting rows up from the bottom: see
``engine/maps.py``); a robot faces N/E/S/W and each action waits, turns or moves one cell
forward (:class:`engine.types.Action`), so a host without headings sees a turn as a wait.
The host must apply every action: the fleet's own positions are what it predicts, and
:meth:`step` refuses to go on if the host reports others (``positions=``).
"""

from __future__ import annotations

from collections.abc import Sequence

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.engine.types import DIRS, Action
from karma_dmapf.protocol import messages as m
from karma_dmapf.sim.bus import Bus

#: Ticks the fleet's configuration allows (the host decides when to stop).
ENDLESS = 10**8


class _SteppingBus(Bus):
    """The in-memory bus, paused whenever the coordinator would start the next tick."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.held: list = []

    def coordinator_said(self, tick: int, out: list) -> None:
        """Keep the next Tick (and a Freeze before it) for the next :meth:`Fleet.step`."""
        for k, (_dest, msg) in enumerate(out):
            if type(msg) in (m.Tick, m.Freeze):
                self.held = out[k:]
                del out[k:]
                return


class Fleet:
    """A fleet of robots planned by negotiation, driven one step at a time from outside."""

    def __init__(self, floor: str, starts: Sequence[tuple[int, int]], policy: str = "karma", seed: int = 0,
                 headings: Sequence[int] | None = None, **settings) -> None:
        """``floor``: a built-in map name or a map's text; ``starts``: one free (x, y) per robot;
        ``settings``: any other :class:`SimConfig` field (tau, make_way, planning_horizon, ...)."""
        if settings.get("shelf_cap"):
            raise ValueError("shelf_cap: the host hands out the goals, so who works is the host's to cap")
        headings = list(headings) if headings is not None else [0] * len(starts)
        if len(headings) != len(starts):
            raise ValueError(f"{len(starts)} starts but {len(headings)} headings")
        self.config = SimConfig(map=floor, agents=len(starts), ticks=ENDLESS, policy=policy, seed=seed,
                                tasks="lifelong", **settings)
        layout = Layout(agents=tuple((x, y, h) for (x, y), h in zip(starts, headings)))
        self._layout = layout
        self.grid = grid_for(self.config)
        view = TrajectoryView(self.grid, self.config.depth)
        streams = make_streams(self.config.streams, self.config.seed)
        self._coordinator = CoordinatorBrain(self.config, streams=streams, layout=layout)
        self._coordinator.desk.goal_source = self._goal_of
        self._agents = {a: AgentBrain(a, self.config, view=view, streams=streams) for a in self._coordinator.ids}
        self._view = view
        self._bus = _SteppingBus(self._coordinator, self._agents)
        self._goals: list[int] = []
        self._expected: list[tuple[int, int]] = []  # where the last actions put the robots
        self._started = False
        self.steps = 0

    def _goal_of(self, agent: int) -> int | None:
        return self._goals[agent - 1]

    @property
    def positions(self) -> list[tuple[int, int, int]]:
        """Every robot's (x, y, heading) now, as the fleet has them."""
        if not self._started:
            return list(self._layout.agents)
        return [(*self.grid.xy(self._view.cell(a)), self._view.heading(a)) for a in sorted(self._agents)]

    @property
    def goals_reached(self) -> int:
        """Goals reached so far (the fleet's own throughput count)."""
        return sum(len(v) for v in self._coordinator.completed.values())

    def step(self, goals: Sequence[tuple[int, int]],
             positions: Sequence[tuple[int, int]] | None = None) -> list[int]:
        """The action each robot takes next, given every robot's current goal (a free cell).

        A robot standing on its goal has reached it: the host gives it its next one at the
        following step (a goal is read when a robot needs one). ``positions``, if given, must be
        where the last actions put the robots.
        """
        if len(goals) != len(self._agents):
            raise ValueError(f"{len(goals)} goals for {len(self._agents)} robots")
        cells = []
        for x, y in goals:
            if not self.grid.is_free(x, y):
                raise ValueError(f"goal {(x, y)} is not a free cell of the map")
            cells.append(self.grid.cell(x, y))
        if positions is not None and self._expected and self._expected != [tuple(p) for p in positions]:
            raise ValueError("the host's positions differ from the fleet's: every action must be applied")
        self._goals = cells
        if not self._started:  # the start, then the first tick (in which nobody has moved yet)
            self._started = True
            self._bus.run(self._coordinator.start())
        held, self._bus.held = self._bus.held, []
        self._bus.run(held)
        self.steps += 1
        actions = [int(self._next_action(a)) for a in sorted(self._agents)]
        self._expected = [(x + dx, y + dy) for (x, y, _), (dx, dy) in
                          zip(self.positions, (self.move(k, a) for k, a in enumerate(actions)))]
        return actions

    def _next_action(self, agent: int) -> Action:
        remaining = self._view.remaining(agent)
        return Action(remaining[0]) if remaining else Action.WAIT

    def move(self, index: int, action: int) -> tuple[int, int]:
        """The (dx, dy) robot ``index`` (0-based) makes with ``action`` from where it stands."""
        if action in (Action.WAIT, Action.LEFT, Action.RIGHT):
            return 0, 0
        if self._started:
            cell, h = self._view.pose(sorted(self._agents)[index])
        else:
            x, y, h = self._layout.agents[index]
            cell = self.grid.cell(x, y)
        (x, y), (nx, ny) = self.grid.xy(cell), self.grid.xy(self.grid.move(cell, h, action)[0])
        return nx - x, ny - y

    @staticmethod
    def direction(heading: int) -> tuple[int, int]:
        """The (dx, dy) of a heading."""
        return DIRS[heading]
