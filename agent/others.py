"""What an agent knows of the other robots: their routes as they publish them, the cells the
coordinator says they claim, and the robots that stopped. It writes only their entries of the
agent's trajectory view; the agent's own route is the brain's."""

from __future__ import annotations

from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.reservations import Trajectory as Traj
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import Refusals


class Others:
    """Agent ``me``'s picture of the rest of a fleet of ``agents`` robots."""

    def __init__(self, me: int, agents: int, grid: Grid, view: TrajectoryView, refusals: Refusals) -> None:
        self.me = me
        self.agents = agents
        self.grid = grid
        self.view = view
        self.refusals = refusals
        self.start: dict[int, tuple[int, int]] = {}  # agent -> (cell, heading) the Start placed it on

    def placed(self, poses: list[m.AgentPose]) -> None:
        """The poses the Start placed the robots on (where each one's first route must begin)."""
        self.start = {p.agent: (self.grid.cell(p.x, p.y), p.heading) for p in poses}

    def take(self, msg: m.Trajectory) -> None:
        """Take in another agent's route if it is newer and starts where the robot stands."""
        view, grid = self.view, self.grid
        if msg.agent == self.me or msg.agent in view.ghosts:
            return
        known = view.trajectories.get(msg.agent)
        if known is not None and known.version >= msg.version:
            return
        wrong = self._discontinuous(msg, known)
        if wrong is not None:
            # the old route stays: a route that does not continue it is a teleport (or a lie)
            self.refusals.refuse(type(msg).__name__, msg.sender, "route", wrong)
            return
        view.update(Traj.build(grid, msg.agent, msg.version, msg.t0, grid.cell(msg.x, msg.y), msg.heading,
                               msg.actions))

    def _discontinuous(self, msg: m.Trajectory, known: Traj | None) -> str | None:
        """Why a new route of another agent cannot be taken (None: it starts where the robot stands)."""
        # Whatever its version: a route that skips one is held to the last this agent has. Over a
        # network a skip is a route fetched before the one between has come; that one comes later
        # on the sender's ordered key, and the fetched one after it, so the refusal heals itself.
        here = (self.grid.cell(msg.x, msg.y), msg.heading)
        said = f"agent {msg.agent}'s route {msg.version} starts at ({msg.x}, {msg.y}, {msg.heading}) at tick {msg.t0}"
        if msg.t0 > self.view.tick + 1:  # this agent may be a tick behind the sender, never more
            return f"{said}, after tick {self.view.tick + 1}"
        if known is None:
            placed = self.start.get(msg.agent)
            return None if placed is None or here == placed else f"{said}, not where the Start placed it"
        k = known.offset(msg.t0)
        if msg.t0 < known.t0 or (known.cells[k], known.heads[k]) != here:
            return f"{said}, where route {known.version} has it elsewhere"
        return None

    def take_claims(self, msg: m.Tick) -> None:
        """Take in the cells a Tick says robots claim (right of way)."""
        view = self.view
        if (msg.claims or view.claims) and msg.claims is not view.claims_from:
            # (the simulator's agents share one view and get one Tick: its claims are read once)
            view.set_claims({c.agent: tuple(self.grid.cell(x, y) for x, y in c.cells) for c in msg.claims})
            view.claims_from = msg.claims

    def stopped(self, msg: m.Gone) -> None:
        """A robot stopped for good: it blocks the cells the coordinator names from now on."""
        cells = [self.grid.cell(x, y) for x, y in msg.cells]
        if msg.agent in self.view.trajectories and msg.agent != self.me:
            here = self.view.cell(msg.agent)
            if here not in cells:
                # Our pictures of the stopped robot differ (a forged route reached one of us):
                # refusing the Gone would keep negotiating with a robot that never answers, so
                # it is taken out all the same, blocking where the coordinator and we saw it.
                self.refusals.refuse("Gone", msg.sender, "cells", f"agent {msg.agent} stands elsewhere than "
                                     f"{msg.cells}; blocked there too")
                cells.append(here)
        self.view.make_ghost(msg.agent, cells)  # more cells join

    def missing(self, versions: list[int]) -> list[int]:
        """Agents whose trajectory this agent holds in an older version than the fleet vector
        ``versions`` says."""
        mine = self.view.versions(self.agents)
        if versions is mine or versions == mine:  # the common case, a sender with the same view
            return []
        trajs, ghosts = self.view.trajectories, self.view.ghosts
        return [a for a, v in enumerate(versions, 1)
                if v and a != self.me and a not in ghosts and (a not in trajs or trajs[a].version < v)]
