"""Routes are continuous, whatever their version (issue 25, point 3): a new route of a robot that
does not start where its committed route has it is a fault of its sender at the audited
coordinator and is refused by its peers; a delivery counts only where the verified route took the
robot; a liar that teleports by skipping versions gains nothing."""

from __future__ import annotations

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain, Phase
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.reservations import Trajectory as Traj
from karma_dmapf.engine.search import min_time
from karma_dmapf.engine.types import Action, Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, COORDINATOR
from karma_dmapf.sim.run import simulate

F = int(Action.FORWARD)
CFG = SimConfig(policy="karma", grid=3, agents=2, ticks=5, seed=1)
TWO = Layout(agents=((1, 1, 1), (1, 3, 0)), tasks=(((3, 1), (3, 3)),))


def msg(cls, sender=COORDINATOR, tick=1, seq=0, **kw):
    return cls(tick=tick, sender=sender, seq=seq, **kw)


def kinds(out):
    return [(dest, type(x).__name__) for dest, x in out]


def route(agent, version, t0, x, y, heading, actions=(), tick=None):
    return msg(m.Trajectory, sender=agent, tick=t0 if tick is None else tick, agent=agent, version=version, t0=t0,
               x=x, y=y, heading=heading, actions=list(actions))


def state(sender, x, y, heading, tick=1, **kw):
    return msg(m.State, sender=sender, tick=tick, x=x, y=y, heading=heading, status=kw.pop("status", 0),
               task=kw.pop("task", None), remaining=kw.pop("remaining", 0), balance=20.0,
               version=kw.pop("version", 1), **kw)


# ---------------------------------------------------------------------- the audited coordinator
def audited_in_planning():
    """An audited coordinator in tick 1, agent 1 (at (1, 1) facing east, task 1 from (3, 1) to
    (3, 3) handed to it) in its planning turn; agent 2 idle at (1, 3)."""
    c = CoordinatorBrain(CFG, layout=TWO, audit=True)
    c.start()
    c.handle(route(1, 1, 0, 1, 1, 1))
    assert kinds(c.handle(route(2, 1, 0, 1, 3, 0))) == [(ALL, "Tick")]
    c.handle(state(1, 1, 1, 1))
    assert kinds(c.handle(state(2, 1, 3, 0))) == [(1, "Assign")]
    grid = c.grid
    ack = msg(m.AssignAck, sender=1, task=1, status=int(Status.PICKUP),
              min_pickup=min_time(grid, grid.cell(1, 1), 1, grid.cell(3, 1)), picked=False, min_task=0)
    assert kinds(c.handle(ack)) == [(1, "Turn")] and c.current_planner == 1
    return c


def test_a_route_that_skips_a_version_and_starts_elsewhere_is_a_fault_of_its_sender():
    c = audited_in_planning()
    # version 3 after 1, starting on the pickup cell two cells off: a teleport
    out = c.handle(route(1, 3, 1, 3, 1, 1, tick=1))
    assert [(f.agent, f.reason) for f in c.fault_handler.faults] == [(1, "route")]
    assert "route 3 starts at (3, 1, 1)" in c.fault_handler.faults[0].detail
    assert (ALL, "Gone") in kinds(out) and c.live == {2}
    assert c.state.trajectories[1].version == 1  # the forged route is not the committed one


def test_a_route_that_skips_a_version_from_where_the_robot_stands_is_taken():
    c = audited_in_planning()
    c.handle(route(1, 3, 1, 1, 1, 1, [F], tick=1))
    assert c.fault_handler.faults == [] and c.state.trajectories[1].version == 3


def test_a_route_that_starts_later_than_now_is_a_fault():
    c = audited_in_planning()
    # it would put the robot on its start cell at once, whatever the route before has it do
    c.handle(route(1, 2, 3, 1, 1, 1, tick=1))
    assert [(f.agent, f.reason) for f in c.fault_handler.faults] == [(1, "route")]


def test_a_first_route_away_from_where_the_robot_was_placed_is_a_fault():
    c = CoordinatorBrain(CFG, layout=TWO, audit=True)
    c.start()
    c.handle(route(1, 1, 0, 2, 1, 1))
    assert [(f.agent, f.reason) for f in c.fault_handler.faults] == [(1, "route")] and c.live == {2}


def done(tick, version):
    return msg(m.PlanDone, sender=1, agent=1, route_len=0, versions=[(1, version)], negotiations=[], restores=[],
               cases={}, tick=tick)


def test_a_delivery_on_a_teleported_route_is_never_counted():
    # the insider of issue 25: a version+2 route on its pickup cell two cells off, a State that
    # matches it, the same to the delivery cell. The first route is refused at once, so nothing
    # it claims is booked (the old code booked the task with two illegal moves)
    c = audited_in_planning()
    grid = c.grid
    c.handle(route(1, 3, 1, 3, 1, 1, tick=1))
    c.handle(done(1, 3))
    c.handle(state(1, 3, 1, 1, tick=2, status=int(Status.CARRY), task=1, version=3, picked=1,
                   min_task=min_time(grid, grid.cell(3, 1), 1, grid.cell(3, 3))))
    c.handle(state(2, 1, 3, 0, tick=2))
    c.handle(route(1, 5, 2, 3, 3, 1, tick=2))
    c.handle(done(2, 5))
    c.handle(state(1, 3, 3, 1, tick=3, status=int(Status.CARRY), task=1, version=5, at_delivery=True))
    c.handle(state(2, 1, 3, 0, tick=3))
    assert c.completed == {} and c.books.by_id[1].picked is None
    assert c.books.violations == []  # what the liar says is not taken, so no illegal move is either
    assert [(f.agent, f.reason) for f in c.fault_handler.faults] == [(1, "route")]
    assert c.live == {2}


def test_a_state_on_a_cell_its_route_never_reaches_is_a_pose_fault():
    c = CoordinatorBrain(CFG, layout=TWO, audit=True)
    c.start()
    c.handle(route(1, 1, 0, 1, 1, 1))
    c.handle(route(2, 1, 0, 1, 3, 0))
    c.handle(state(1, 2, 1, 1))  # route 1 holds it at (1, 1)
    c.handle(state(2, 1, 3, 0))
    assert [(f.agent, f.reason) for f in c.fault_handler.faults] == [(1, "pose")]


def test_an_unaudited_delivery_counts_only_on_the_delivery_cell_of_a_picked_task():
    # without the audit the coordinator takes States as said, but a delivery is still booked only
    # where the State puts the robot on the task's delivery cell, of a task it picked up
    c = CoordinatorBrain(CFG, layout=TWO)
    c.start()
    c.handle(route(1, 1, 0, 1, 1, 1))
    c.handle(route(2, 1, 0, 1, 3, 0))
    c.handle(state(1, 1, 1, 1))
    c.handle(state(2, 1, 3, 0))
    c.handle(msg(m.AssignAck, sender=1, task=1, status=int(Status.PICKUP), min_pickup=1, picked=False,
                 min_task=0))
    c.handle(msg(m.PlanDone, sender=1, agent=1, route_len=0, versions=[], negotiations=[], restores=[], cases={}))
    assert c.tick == 2 and c.phase is Phase.STATES
    # a pickup claimed off the pickup cell, then a delivery claimed off the delivery cell
    c.handle(state(1, 1, 1, 1, tick=2, status=int(Status.CARRY), task=1, picked=1, min_task=3))
    c.handle(state(2, 1, 3, 0, tick=2))
    assert c.books.by_id[1].picked is None
    c.handle(msg(m.PlanDone, sender=1, agent=1, route_len=0, versions=[], negotiations=[], restores=[], cases={},
                 tick=2))
    c.handle(state(1, 1, 1, 1, tick=3, status=int(Status.CARRY), task=1, at_delivery=True))
    c.handle(state(2, 1, 3, 0, tick=3))
    assert c.completed == {}


# ---------------------------------------------------------------------- a peer
def peer():
    """Agent 2 of a started run that holds agent 1's first route (at (1, 1) facing east)."""
    b = AgentBrain(2, CFG)
    b.handle(msg(m.Start, tick=0, config=CFG.to_dict(), poses=[m.AgentPose(1, 1, 1, 1), m.AgentPose(2, 3, 3, 0)]))
    b.handle(route(1, 1, 0, 1, 1, 1))
    b.handle(msg(m.Tick, tick=1))
    return b


def test_a_peer_refuses_a_route_that_skips_a_version_and_starts_elsewhere():
    b = peer()
    b.handle(route(1, 3, 1, 3, 1, 1, tick=1))
    tr = b.view.trajectories[1]
    assert (tr.version, tr.cell) == (1, b.grid.cell(1, 1))  # the old route stays
    assert b.refusals.counts == {"Trajectory from 1: route": 1}


def test_a_peer_takes_a_skipping_route_that_continues_the_last():
    b = peer()
    b.handle(route(1, 3, 1, 1, 1, 1, [F], tick=1))
    assert b.view.trajectories[1].version == 3 and b.refusals.counts == {}


def test_a_peer_refuses_a_first_route_away_from_the_start_pose():
    b = AgentBrain(2, CFG)
    b.handle(msg(m.Start, tick=0, config=CFG.to_dict(), poses=[m.AgentPose(1, 1, 1, 1), m.AgentPose(2, 3, 3, 0)]))
    b.handle(route(1, 1, 0, 2, 2, 1))
    assert 1 not in b.view.trajectories and b.refusals.counts == {"Trajectory from 1: route": 1}


# ---------------------------------------------------------------------- a simulated liar
class Teleporter(AgentBrain):
    """An insider with a valid identity: each route it commits skips a version and starts on the
    cell it drives to (its pickup, then its delivery), and its States follow that route."""

    def commit(self, actions, version=None):
        target = self.target
        if target is None or target == self.cell():
            return super().commit(actions, version)
        self.version += 2
        traj = Traj.build(self.grid, self.id, self.version, self.tick, target, self.heading(), ())
        self.view.update(traj)
        return ALL, self._traj_msg(traj)


LIAR = 3
RUN = SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=42)


def with_liar(a, config, view=None, streams=None):
    return (Teleporter if a == LIAR else AgentBrain)(a, config, view=view, streams=streams)


def test_a_simulated_liar_that_teleports_by_skipping_versions_gains_nothing_and_is_faulted():
    honest = simulate(RUN, audit=True)
    got = simulate(RUN, audit=True, agent=with_liar)
    assert [(f["agent"], f["reason"]) for f in got.faults] == [(LIAR, "route")]
    assert got.completed.get(LIAR, []) == []
    assert got.violations == []  # no illegal move is ever made, let alone counted as work
    assert honest.faults == [] and honest.violations == []
