"""The brains fed one message at a time, as a network would (late, twice, out of turn), without
any bus: what each one answers, and what it refuses."""

from __future__ import annotations

import logging

import pytest

from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain, Phase
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.types import Action, Status
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.messages import ALL, COORDINATOR

F = int(Action.FORWARD)
CFG = SimConfig(policy="karma", grid=3, agents=2, ticks=5, seed=1)


def msg(cls, sender=COORDINATOR, tick=1, seq=0, **kw):
    return cls(tick=tick, sender=sender, seq=seq, **kw)


def kinds(out):
    return [(dest, type(x).__name__) for dest, x in out]


def planner_in_its_turn(versions=(1, 1)):
    """Agent 1 at (1, 1) facing east with a task to (3, 1); agent 2 idle at (2, 1), in the way.
    Returns the brain after its Turn (requiring the fleet vector ``versions``), and what it sent."""
    a = AgentBrain(1, CFG)
    a.handle(msg(m.Start, tick=0, config=CFG.to_dict(), poses=[m.AgentPose(1, 1, 1, 1), m.AgentPose(2, 2, 1, 0)]))
    a.handle(msg(m.Trajectory, sender=2, tick=0, agent=2, version=1, t0=0, x=2, y=1, heading=0, actions=[]))
    a.handle(msg(m.Tick, tick=1))
    a.handle(msg(m.Assign, agent=1, task=7, pickup_x=3, pickup_y=1, delivery_x=3, delivery_y=3))
    out = a.handle(msg(m.Turn, agent=1, index=0, versions=list(versions), expect=[2, 0]))
    return a, out


def test_a_turn_asks_its_partner_and_waits():
    a, out = planner_in_its_turn()
    assert kinds(out) == [(2, "Offer")]
    offer = out[0][1]
    assert offer.actions == [F, F] and offer.round == 1 and a.asking == (2, 1)


def test_a_bid_that_comes_after_the_timeout_changes_nothing():
    a, _ = planner_in_its_turn()
    out = a.bid_timed_out()
    decision = out[0][1]
    assert kinds(out)[0] == (2, "Decision") and not decision.heard and not decision.other_yields
    late = msg(m.Bid, sender=2, to=1, round=1, delta_j=1, has_alternative=True, alternative=[F], idle=False,
               balance=20.0)
    assert a.handle(late) == []


def test_a_partner_that_stops_mid_negotiation_is_an_obstacle_and_the_turn_goes_on():
    a, _ = planner_in_its_turn()
    out = a.handle(msg(m.Gone, agent=2, cells=[(2, 1)]))
    assert kinds(out)[0] == (2, "Decision")
    assert kinds(out)[-1] == (COORDINATOR, "PlanDone")
    done = out[-1][1]
    assert done.route_len > 2  # round the stopped robot
    assert done.delivered == [(2, 1)]  # the Decision it sent (counted for 2's next Tick)


def test_the_plan_done_names_the_routes_the_turn_committed_and_no_others():
    a, _ = planner_in_its_turn()
    out = a.handle(msg(m.Bid, sender=2, to=1, round=1, delta_j=1, has_alternative=True, alternative=[F],
                       idle=False, balance=20.0))
    decision, mine, done = (x for _, x in out)
    assert decision.other_yields and mine.agent == 1
    # the partner's alternative (the version the Decision gave it) and the planner's own route:
    # the next Turn must require both, and the partner's broadcast may reach the coordinator later
    assert done.versions == [(1, mine.version), (2, decision.version)]
    a, _ = planner_in_its_turn()
    out = a.bid_timed_out()  # nobody gave way: the planner's own route round the partner only
    assert kinds(out)[1:] == [(ALL, "Trajectory"), (COORDINATOR, "PlanDone")]
    assert out[-1][1].versions == [(1, a.version)]


def test_a_turn_waits_for_the_routes_its_fleet_vector_requires():
    # agent 2's entry (index 1) asks for its route 2, which this agent has not heard yet
    a, out = planner_in_its_turn(versions=(1, 2))
    assert out == []
    assert a.wanted() == [2]
    out = a.handle(msg(m.Trajectory, sender=2, tick=1, agent=2, version=2, t0=1, x=2, y=1, heading=0,
                       actions=[int(Action.WAIT)] * 3))
    assert kinds(out) == [(2, "Offer")] and out[0][1].versions == [1, 2]


def test_a_repeated_turn_is_answered_as_before_and_never_planned_twice():
    a, _ = planner_in_its_turn()
    out = a.handle(msg(m.Bid, sender=2, to=1, round=1, delta_j=1, has_alternative=True, alternative=[F],
                       idle=False, balance=20.0))
    done = out[-1][1]
    calls = a.planner.calls
    again = a.handle(msg(m.Turn, agent=1, index=0, versions=[1, 1], expect=[2, 0]))
    assert kinds(again) == [(COORDINATOR, "PlanDone")]
    assert again[0][1].seq != done.seq and again[0][1].negotiations == done.negotiations
    assert a.planner.calls == calls


def test_the_partner_settles_from_the_offer_its_bid_and_the_verdict():
    b = AgentBrain(2, CFG)
    b.handle(msg(m.Start, tick=0, config=CFG.to_dict(), poses=[m.AgentPose(1, 1, 1, 1), m.AgentPose(2, 2, 1, 0)]))
    b.handle(msg(m.Trajectory, sender=1, tick=0, agent=1, version=1, t0=0, x=1, y=1, heading=1, actions=[]))
    b.handle(msg(m.Tick, tick=1))
    b.handle(msg(m.Assign, agent=2, task=8, pickup_x=2, pickup_y=3, delivery_x=1, delivery_y=3))
    bid = b.handle(msg(m.Offer, sender=1, to=2, round=1, actions=[F, F], delta_i=4, balance=20.0,
                       versions=[1, 1], expect=1))
    assert kinds(bid) == [(1, "Bid")] and bid[0][1].has_alternative
    dj = bid[0][1].delta_j
    out = b.handle(msg(m.Decision, sender=1, to=2, round=1, other_yields=True, coin=None, version=2,
                       payment=float(max(0, dj))))
    assert kinds(out) == [(ALL, "Trajectory")] and out[0][1].version == 2
    assert b.balance == 20.0 + max(0, dj)
    # the same negotiation's levy, or a decision for no bid of ours, changes nothing more
    assert b.handle(msg(m.Decision, sender=1, to=2, round=1, other_yields=True, coin=None, version=2,
                        payment=5.0)) == []
    assert b.balance == 20.0 + max(0, dj)


# ---------------------------------------------------------------------- the coordinator
TWO = Layout(agents=((1, 1, 1), (3, 3, 0)), tasks=(((2, 1), (3, 3)),))


def started():
    c = CoordinatorBrain(CFG, layout=TWO)
    c.start()
    c.handle(msg(m.Trajectory, sender=1, tick=0, agent=1, version=1, t0=0, x=1, y=1, heading=1, actions=[]))
    out = c.handle(msg(m.Trajectory, sender=2, tick=0, agent=2, version=1, t0=0, x=3, y=3, heading=0, actions=[]))
    assert kinds(out) == [(ALL, "Tick")] and c.phase is Phase.STATES
    return c


def state(sender, x, y, heading, tick=1, **kw):
    return msg(m.State, sender=sender, tick=tick, x=x, y=y, heading=heading, status=kw.pop("status", 0),
               task=kw.pop("task", None), remaining=0, balance=20.0, version=kw.pop("version", 1), **kw)


def test_messages_out_of_phase_are_counted_and_logged_once_per_sender_and_kind(caplog):
    c = started()
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            assert c.handle(msg(m.AssignAck, sender=1, task=1, status=1, min_pickup=1, picked=False,
                                min_task=0)) == []
        assert c.handle(msg(m.Report, sender=2, astar_calls=3, balance=20.0)) == []
    assert c.rejected == {"AssignAck: not expected in phase states": 3, "Report: not expected in phase states": 1}
    assert len([r for r in caplog.records if "rejected" in r.message]) == 2
    assert c.phase is Phase.STATES and c.tick == 1


def test_the_tick_runs_its_stages_and_waits_for_every_acknowledgement():
    c = started()
    c.handle(state(1, 1, 1, 1))
    out = c.handle(state(2, 3, 3, 0))
    assert kinds(out) == [(1, "Assign")] and c.phase is Phase.ACKS
    ack = msg(m.AssignAck, sender=1, task=1, status=int(Status.PICKUP), min_pickup=1, picked=False, min_task=0)
    wrong = msg(m.AssignAck, sender=2, task=1, status=1, min_pickup=1, picked=False, min_task=0)
    assert c.handle(wrong) == [] and "AssignAck: task 1 was not handed to agent 2 in this tick" in c.rejected
    out = c.handle(ack)
    assert kinds(out) == [(1, "Turn")] and c.phase is Phase.PLANNING and c.current_planner == 1
    assert out[0][1].expect == [2, 0]  # the Assign and the Turn itself (a fleet vector)
    assert c.handle(ack) == []  # acknowledged twice: turned away, not booked again
    done = msg(m.PlanDone, sender=2, agent=2, route_len=1, versions=[], negotiations=[], restores=[], cases={})
    assert c.handle(done) == [] and "PlanDone: not the end of the current planning turn" in c.rejected
    # the turn committed route 2 of agent 1; it names a route 5 of agent 2 too, which no decision
    # of the turn gave it: turned away, or every later Turn would wait for a route that never comes
    done = msg(m.PlanDone, sender=1, agent=1, route_len=1, versions=[(1, 2), (2, 5)], negotiations=[],
               restores=[], cases={}, delivered=[(2, 1), (ALL, 2)])
    # no Tick before the coordinator holds route 2 of agent 1 (the interlock checks it)
    assert c.handle(done) == [] and c.phase is Phase.ROUTES
    assert "PlanDone: a version of agent 2, whose route the turn did not commit" in c.rejected
    out = c.handle(msg(m.Trajectory, sender=1, tick=1, agent=1, version=2, t0=1, x=1, y=1, heading=1, actions=[F]))
    assert kinds(out) == [(ALL, "Tick")] and c.tick == 2
    assert out[0][1].expect == [2, 3]  # 1: the Assign and the Turn; 2: a Decision and two levies


@pytest.mark.parametrize("order, after_ack", [("v2", "Turn"), ("v1", "Tick")])
def test_the_step_order_is_a_table_of_stages(order, after_ack):
    # v2 assigns, then plans in the same tick: the new task's robot gets a Turn at once; v1 plans
    # first (nobody has a task yet), then assigns and closes the tick: the robot plans next tick
    cfg = SimConfig(policy="karma", grid=3, agents=2, ticks=5, seed=1, step_order=order)
    c = CoordinatorBrain(cfg, layout=TWO)
    c.start()
    for a, (x, y, h) in ((1, (1, 1, 1)), (2, (3, 3, 0))):
        c.handle(msg(m.Trajectory, sender=a, tick=0, agent=a, version=1, t0=0, x=x, y=y, heading=h, actions=[]))
    c.handle(state(1, 1, 1, 1))
    assert kinds(c.handle(state(2, 3, 3, 0))) == [(1, "Assign")]
    out = c.handle(msg(m.AssignAck, sender=1, task=1, status=int(Status.PICKUP), min_pickup=1, picked=False,
                       min_task=0))
    assert [name for _, name in kinds(out)] == [after_ack]
    assert [s.value for s in c.order.stages] == (["close", "top up", "assign", "plan"] if order == "v2"
                                                 else ["plan", "top up", "assign", "close"])


def test_a_state_that_overtakes_its_route_waits_for_it():
    # after a Freeze an agent publishes its hold-still route (on its broadcast key) and then its
    # State (on its key to the coordinator): a network may deliver the State first
    c = started()
    assert c.handle(state(1, 1, 1, 1, version=2)) == []
    assert c.handle(state(2, 3, 3, 0)) == [] and c.phase is Phase.STATES  # route 2 of agent 1 not here yet
    out = c.handle(msg(m.Trajectory, sender=1, tick=1, agent=1, version=2, t0=1, x=1, y=1, heading=1, actions=[]))
    assert kinds(out) == [(1, "Assign")] and c.fault_handler.faults == [] and c.phase is Phase.ACKS


def test_a_state_whose_route_never_comes_stops_its_agent_when_the_phase_times_out():
    c = started()
    c.handle(state(1, 1, 1, 1, version=2))
    c.handle(state(2, 3, 3, 0))
    out = c.overdue()
    assert (ALL, "Gone") in kinds(out) and c.state.live == {2} and c.fault_handler.stalls == 1
    assert c.phase is not Phase.STATES


def test_a_gone_that_disagrees_with_the_view_still_takes_the_robot_out():
    # the coordinator saw agent 2 at (3, 3), this agent's view has it at (2, 1) (a forged route
    # reached one of them): the robot leaves the negotiations all the same, blocked at both
    a, _ = planner_in_its_turn()
    a.handle(msg(m.Gone, agent=2, cells=[(3, 3)]))
    assert 2 not in a.view.trajectories
    assert set(a.view.ghosts[2]) == {a.grid.cell(3, 3), a.grid.cell(2, 1)}
    assert a.refusals.counts == {"Gone from 0: cells": 1}
