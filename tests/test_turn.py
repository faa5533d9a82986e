"""Algorithm 1 driven by hand: a planner's turn with a scripted partner, no bus, no brain."""

from __future__ import annotations

from dataclasses import replace

import pytest

from karma_dmapf.engine import karma
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import Grid
from karma_dmapf.engine.planning import Planner
from karma_dmapf.engine.reservations import Trajectory, TrajectoryView
from karma_dmapf.engine.streams import make_streams
from karma_dmapf.engine.traffic.rules import Traffic
from karma_dmapf.engine.turn import SILENT, Ask, Bid, Rules, Settled, plan_turn
from karma_dmapf.engine.types import Action

F, W = Action.FORWARD, Action.WAIT


def world(size=5, others=((2, (2, 1), 0, ()),)):
    """Planner 1 at (1, 1) facing east; other agents (id, cell, heading, route) as given."""
    grid = Grid(size)
    view = TrajectoryView(grid, 20)
    view.update(Trajectory.build(grid, 1, 1, 0, grid.cell(1, 1), 1, ()))
    for aid, (x, y), h, route in others:
        view.update(Trajectory.build(grid, aid, 1, 0, grid.cell(x, y), h, route))
    return grid, view, Planner(grid, 20, 100_000, exact=False)


def rules(policy="utilitarian", agents=2, **kw):
    return Rules.of(SimConfig(policy=policy, grid=3, agents=agents, **kw))


def drive(turn, partner):
    """Run a turn to its end, answering every Ask with ``partner(ask)``; the events and the outcome."""
    events, answer = [], None
    while True:
        try:
            event = turn.send(answer)
        except StopIteration as stop:
            return events, stop.value
        events.append(event)
        answer = partner(event) if type(event) is Ask else None


def test_the_partner_gives_way_and_the_planner_drives_straight_through():
    # 2 stands in 1's way to (3, 1); stepping north costs it 1 action, going round costs 1 more than that
    grid, view, planner = world()
    turn = plan_turn(view, planner, make_streams("keyed", 1), rules(), 1, grid.cell(3, 1), 0, 20.0)
    events, out = drive(turn, lambda ask: Bid(1, (F,), False, 20.0))
    ask, settled = events
    assert (ask.partner, ask.round, ask.route) == (2, 1, (F, F)) and ask.delta_i > 1
    assert settled.record.other_yields and settled.version == 2 and settled.transfers == ()
    assert out.route == (F, F) and out.restored == []
    assert view.trajectories[2].version == 2 and view.cells_now(2)[:2] == (grid.cell(2, 1), grid.cell(2, 2))


def test_a_silent_partner_is_an_obstacle_and_the_planner_goes_round():
    grid, view, planner = world()
    turn = plan_turn(view, planner, make_streams("keyed", 1), rules(), 1, grid.cell(3, 1), 0, 20.0)
    events, out = drive(turn, lambda ask: SILENT)
    (ask, settled) = events
    assert not settled.record.other_yields and not settled.record.alternative and settled.version == 0
    assert len(out.route) > 2 and view.trajectories[2].version == 1  # 2 keeps its place
    cells = grid.replay(grid.cell(1, 1), 1, out.route)[0]
    assert grid.cell(2, 1) not in cells


def test_karma_the_winner_pays_the_yielder_its_delta():
    grid, view, planner = world()
    turn = plan_turn(view, planner, make_streams("keyed", 1), rules("karma"), 1, grid.cell(3, 1), 0, 20.0)
    events, out = drive(turn, lambda ask: Bid(1, (F,), False, 20.0))
    settled = events[1]
    assert settled.transfers == (karma.Payment(1, 2, 1.0),) and settled.record.payment == 1.0
    assert karma.apply(1, 20.0, settled.transfers, karma.Limits(), 2) == 19.0
    assert karma.apply(2, 20.0, settled.transfers, karma.Limits(), 2) == 21.0


def test_no_karma_changes_hands_with_an_idle_partner():
    grid, view, planner = world()
    turn = plan_turn(view, planner, make_streams("keyed", 1), rules("karma"), 1, grid.cell(3, 1), 0, 20.0)
    events, out = drive(turn, lambda ask: Bid(1, (F,), True, 20.0))
    assert not events[1].record.other_yields and events[1].transfers == ()  # an idle j never yields


def test_token_passing_never_asks():
    grid, view, planner = world()
    turn = plan_turn(view, planner, make_streams("keyed", 1), rules("token_passing"), 1, grid.cell(3, 1), 0, 20.0)
    events, out = drive(turn, lambda ask: pytest.fail("token passing negotiated"))
    assert events == [] and len(out.route) > 2


def test_when_the_turn_fails_everyone_who_gave_way_gets_its_route_back():
    # A 3x3 floor whose middle row a stopped robot blocks: the only way from (0, 0) to (2, 0)
    # is through (1, 0), where 2 stands; 2 "gives way" by waiting there, every round, until the
    # rounds run out; then nothing works, not even parking, and 2 gets its old route back.
    grid, view, planner = world(size=3, others=((2, (1, 0), 0, ()),))
    view.update(Trajectory.build(grid, 1, 2, 0, grid.cell(0, 0), 1, ()))
    view.make_ghost(9, [grid.cell(0, 1), grid.cell(1, 1), grid.cell(2, 1)])
    turn = plan_turn(view, planner, make_streams("keyed", 1), rules("utilitarian"), 1, grid.cell(2, 0), 0, 20.0)
    events, out = drive(turn, lambda ask: Bid(0, (W,), False, 20.0))
    asks = [e for e in events if type(e) is Ask]
    assert len(asks) == 10 and all(type(e) is Settled and e.record.other_yields for e in events[1::2])
    assert out.route == () and [(j, actions) for j, _, actions in out.restored] == [(2, ())]
    assert view.remaining(2) == ()


def test_the_rules_of_a_run_come_from_its_configuration():
    r = rules("karma", agents=7, tau=0.3, delta_threshold=0.5, payment="society", min_balance=1, max_balance=50)
    assert r.policy.uses_karma and r.terms.tau == 0.3 and r.terms.threshold == 0.5
    assert r.payment == "society" and r.limits == karma.Limits(1, 50) and r.n_agents == 7
    assert replace(r, payment="peer").payment == "peer"


def test_with_make_way_a_robot_that_cannot_reach_a_far_goal_drives_half_the_horizon_instead_of_stepping_aside():
    from karma_dmapf.engine.maps import parse

    # a corridor one cell wide (y = 1) under a shelf, open above its first cells; robot 2 rests
    # on the goal for the whole table, so no route reaches it
    corridor = parse("type octile\nheight 4\nwidth 14\nmap\n..............\n.....@@@@@@@@@\n..............\n"
                     "@@@@@@@@@@@@@@\n")
    grid = Grid(corridor)
    near_start = {grid.cell(x, y) for x in range(5) for y in range(4)}

    def turn(goal, make_way):
        view = TrajectoryView(grid, 20)
        view.update(Trajectory.build(grid, 1, 1, 0, grid.cell(0, 1), 1, ()))
        view.update(Trajectory.build(grid, 2, 1, 0, goal, 3, ()))
        planner = Planner(grid, 20, 100_000, exact=False, traffic=Traffic(make_way=make_way))
        route = planner.token_passing(view, 1, goal, step_aside=True)
        return grid.replay(grid.cell(0, 1), 1, route)[0][-1] if route else None

    far, near = grid.cell(13, 1), grid.cell(8, 1)
    assert turn(far, make_way=False) in near_start  # the paper's robot parks within ±2
    assert turn(far, make_way=True) == grid.cell(10, 1)  # half the horizon (20) of its 13 moves
    assert turn(near, make_way=True) in near_start  # a goal within half the horizon: it steps aside


@pytest.mark.parametrize("strict", [False, True])
def test_with_strict_swaps_a_bid_never_swaps_with_the_planners_path_where_a_third_robot_shares_it(strict):
    """Planner 1 drives east along y = 1 through (3, 1) at t = 2, where robot 3 arrives from the
    north at t = 2 too; partner 2 comes west along the same row. In the partner's table the
    planner's state at (3, 1) shows robot 3's id, so the paper's swap rule misses the swap of
    t = 1 -> 2 and the partner bids its own head-on route again (Δ_j = 0), which conflict
    detection rejects. With strict swaps the bid goes round it."""
    from helpers import swaps_with

    from karma_dmapf.engine.turn import bid_for

    grid = Grid(7)
    view = TrajectoryView(grid, 20)
    view.update(Trajectory.build(grid, 1, 1, 0, grid.cell(1, 1), 1, ()))
    view.update(Trajectory.build(grid, 2, 1, 0, grid.cell(4, 1), 3, (F, F, F, F)))
    view.update(Trajectory.build(grid, 3, 1, 0, grid.cell(3, 2), 2, (W, F)))
    pi = (F, F, F, F)
    planner = Planner(grid, 20, 100_000, exact=False, traffic=Traffic(strict_swaps=strict))
    bid = bid_for(view, planner, 2, grid.cell(0, 1), 1, pi, False, 20.0)
    path = grid.replay(grid.cell(1, 1), 1, pi)[0]
    assert bid.alternative is not None
    assert swaps_with(grid, grid.cell(4, 1), 3, bid.alternative, path) is not strict
    assert (bid.delta_j > 0) is strict
    assert view.conflicting_agents(1, path) == [2, 3]
