"""One lie or fault at a time (issue 25, point 9): the gate, the audit, the fault handling, the
journal and the right of way, each handed one specific lie or fault, and the precise outcome
checked: the refusal and its reason, the fault and its kind, the task's event, the blocked
cells, the interlock's verdict.

The trust layer is also tested end to end (honest runs, a few forgeries), and those runs let
one-line bugs in its checks through: an honest run never meets a check, a forgery meets only
the first that turns it away. Each trust mutant of benchmarks/mutants.py (issue 25, point 9)
fails a test here within a second; an honest counterpart beside a lie shows that only the lie
made the difference.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from karma_dmapf.coordinator.brain import CoordinatorBrain, Phase
from karma_dmapf.coordinator.journal import Entry, Header, JournalError, JournalWriter, load
from karma_dmapf.coordinator.state import CoordinatorState
from karma_dmapf.engine.config import Layout, SimConfig
from karma_dmapf.engine.results import TaskEvent, TickRecord
from karma_dmapf.engine.search import min_time
from karma_dmapf.engine.tasks import TaskRecord
from karma_dmapf.engine.traffic.right_of_way import claims
from karma_dmapf.engine.types import Action, Status
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import Refusals, World
from karma_dmapf.protocol.codec import encode
from karma_dmapf.protocol.gate import EARLY_SENDERS, Counters, Gate
from karma_dmapf.protocol.messages import ALL, COORDINATOR

F = int(Action.FORWARD)
EAST, NORTH = 1, 0  # DIRS[1] = (1, 0), DIRS[0] = (0, 1)


# ====================================================================== the gate
WORLD, RUN = "w", "r1"
TEN = SimConfig(policy="karma", grid=5, agents=10, ticks=20, seed=1)


def gate(me: int = COORDINATOR, known: bool = True) -> Gate:
    """The gate of process ``me``; the run's dimensions known (as after its Start) or not yet."""
    g = Gate(WORLD, me, Counters(), Refusals(keys.identity(me)))
    if known:
        g.dims = World.of(TEN)
    return g


def route_of(sender: int, seq: int = 1, run: str = RUN) -> bytes:
    return encode(m.Trajectory(run=run, tick=1, sender=sender, seq=seq, agent=sender, version=1, t0=1, x=1, y=1,
                               heading=NORTH, actions=[]))


def state_of(sender: int, seq: int = 1, run: str = RUN) -> bytes:
    return encode(m.State(run=run, tick=1, sender=sender, seq=seq, x=1, y=1, heading=NORTH, status=0, task=None,
                          remaining=0, balance=20.0, version=1))


def only_refusal(g: Gate, key: str, data: bytes, run: str | None = RUN) -> str:
    """Admit a message that must be refused; the one refusal it adds ("kind from sender: reason")."""
    rejected, admitted, before = g.counters.rejected, dict(g.counters.by_type), dict(g.refusals.counts)
    assert g.admit(key, data, run) is None
    assert g.counters.rejected == rejected + 1 and g.counters.by_type == admitted
    (line,) = [k for k, n in g.refusals.counts.items() if n != before.get(k, 0)]
    return line


@pytest.mark.parametrize("key, data, me", [
    (keys.outbox(WORLD, 4, ALL), route_of(2), 3),
    (keys.trajectory(WORLD, 4), route_of(2), 3),  # a queryable's reply
    (keys.outbox(WORLD, 4, COORDINATOR), state_of(2), COORDINATOR),
], ids=["broadcast", "reply", "direct"])
def test_a_message_in_another_agents_name_is_refused_on_every_key_shape(key, data, me):
    # agent 4 may write under its own keys only, and says agent 2 wrote this
    assert only_refusal(gate(me), key, data) == f"{'Trajectory' if me == 3 else 'State'} from 2: key"


def test_the_same_messages_on_their_senders_keys_are_admitted():
    # the counterpart of the forgeries above: only the key made them lies
    assert gate(3).admit(keys.outbox(WORLD, 2, ALL), route_of(2), RUN) is not None
    assert gate(3).admit(keys.trajectory(WORLD, 2), route_of(2), RUN) is not None
    assert gate().admit(keys.outbox(WORLD, 2, COORDINATOR), state_of(2), RUN) is not None


def test_the_last_identity_of_the_run_writes_and_the_next_one_is_no_member():
    g = gate(3)
    assert g.admit(keys.outbox(WORLD, 10, ALL), route_of(10), RUN) is not None
    # one past the last: refused on its key alone, without a table entry of its own (sender -1)
    assert only_refusal(g, keys.outbox(WORLD, 11, ALL), route_of(11)) == "? from -1: key"
    assert 11 not in g.dedup._seen


def test_before_the_run_is_known_the_early_range_ends_exactly_at_its_bound():
    g = gate(3, known=False)
    assert g.admit(keys.outbox(WORLD, EARLY_SENDERS, ALL), route_of(EARLY_SENDERS), None) is not None
    assert only_refusal(g, keys.outbox(WORLD, EARLY_SENDERS + 1, ALL), route_of(EARLY_SENDERS + 1), None) \
        == "? from -1: key"


@pytest.mark.parametrize("run", ["", "r2"])
def test_a_message_of_no_run_or_another_run_is_foreign(run):
    # an empty run id names no run at all: it is not this one's
    g = gate(3)
    assert g.admit(keys.outbox(WORLD, 2, ALL), route_of(2, run=run), RUN) is None
    assert g.counters.foreign == 1 and g.counters.rejected == 0 and g.counters.by_type == {}
    assert g.admit(keys.outbox(WORLD, 2, ALL), route_of(2, seq=2), RUN) is not None


def test_a_repeat_is_dropped_and_a_reused_number_is_not_a_repeat():
    g = gate(3)
    key = keys.outbox(WORLD, 2, ALL)
    assert g.admit(key, route_of(2), RUN) is not None
    assert g.admit(key, route_of(2), RUN) is None and g.counters.duplicates == 1
    other = encode(m.Trajectory(run=RUN, tick=1, sender=2, seq=1, agent=2, version=2, t0=1, x=1, y=1,
                                heading=NORTH, actions=[]))
    assert g.admit(key, other, RUN) is not None and g.counters.duplicates == 1


def test_a_message_in_this_processs_name_it_never_sent_is_impersonation_and_its_own_an_echo():
    g = gate(3)
    key = keys.outbox(WORLD, 3, ALL)
    g.sent(route_of(3))
    assert g.admit(key, route_of(3), RUN) is None and g.counters.echoes == 1 and g.counters.rejected == 0
    assert only_refusal(g, key, route_of(3, seq=2)) == "Trajectory from 3: impersonation"


def test_a_direct_message_on_anothers_key_is_not_for_this_process():
    # agent 3 hears a State its peer addressed to agent 5 (only negotiations are overheard)
    assert only_refusal(gate(3), keys.outbox(WORLD, 2, 5), state_of(2)) == "State from 2: address"


# ====================================================================== the audit
TWO = SimConfig(policy="karma", grid=3, agents=2, ticks=5, seed=1)
LAYOUT = Layout(agents=((1, 1, EAST), (1, 3, NORTH)), tasks=(((3, 1), (3, 3)),))


def say(cls, sender=COORDINATOR, tick=1, **kw):
    return cls(tick=tick, sender=sender, **kw)


def route(agent, version, t0, x, y, heading, actions=(), tick=None):
    return say(m.Trajectory, sender=agent, tick=t0 if tick is None else tick, agent=agent, version=version, t0=t0,
               x=x, y=y, heading=heading, actions=list(actions))


def state(sender, x, y, heading, tick, **kw):
    kw = {"status": 0, "task": None, "remaining": 0, "balance": 20.0, "version": 1, **kw}
    return say(m.State, sender=sender, tick=tick, x=x, y=y, heading=heading, **kw)


def done(tick, version, **kw):
    return say(m.PlanDone, sender=1, tick=tick, agent=1, route_len=0, versions=[(1, version)], negotiations=[],
               restores=[], cases={}, **kw)


def kinds(out):
    return [(dest, type(x).__name__) for dest, x in out]


def faults(c: CoordinatorBrain) -> list[tuple[int, int, str]]:
    return [(f.agent, f.tick, f.reason) for f in c.fault_handler.faults]


def planning() -> CoordinatorBrain:
    """An audited coordinator in agent 1's planning turn of tick 1: agent 1 at (1, 1) facing east
    drives to task 1's pickup (3, 1) (delivery (3, 3)); agent 2 idle at (1, 3)."""
    c = CoordinatorBrain(TWO, layout=LAYOUT, audit=True)
    c.start()
    c.handle(route(1, 1, 0, 1, 1, EAST))
    c.handle(route(2, 1, 0, 1, 3, NORTH))
    c.handle(state(1, 1, 1, EAST, 1))
    assert kinds(c.handle(state(2, 1, 3, NORTH, 1))) == [(1, "Assign")]
    grid = c.grid
    c.handle(say(m.AssignAck, sender=1, task=1, status=int(Status.PICKUP),
                 min_pickup=min_time(grid, grid.cell(1, 1), EAST, grid.cell(3, 1)), picked=False, min_task=0))
    assert c.phase is Phase.PLANNING and c.current_planner == 1
    return c


def tick_two(forward: bool) -> CoordinatorBrain:
    """:func:`planning`'s coordinator in tick 2's states: agent 1's turn committed route 2 (one
    step east) if ``forward``, else kept route 1 (standing)."""
    c = planning()
    if forward:
        c.handle(route(1, 2, 1, 1, 1, EAST, [F], tick=1))
    assert kinds(c.handle(done(1, 2 if forward else 1))) == [(ALL, "Tick")]
    assert c.tick == 2 and c.phase is Phase.STATES
    return c


def test_an_honest_state_of_tick_two_is_no_fault():
    c = tick_two(forward=True)
    c.handle(state(1, 2, 1, EAST, 2, status=int(Status.PICKUP), task=1, version=2))
    c.handle(state(2, 1, 3, NORTH, 2))
    assert faults(c) == [] and c.live == {1, 2}


def test_a_state_on_the_right_pose_naming_another_route_version_is_a_pose_fault():
    # where route 2 has the robot, but said to be on route 1 (which keeps it at (1, 1))
    c = tick_two(forward=True)
    c.handle(state(1, 2, 1, EAST, 2, status=int(Status.PICKUP), task=1, version=1))
    out = c.handle(state(2, 1, 3, NORTH, 2))
    assert faults(c) == [(1, 2, "pose")] and "on route 1 where route 2" in c.fault_handler.faults[0].detail
    assert (ALL, "Gone") in kinds(out) and c.live == {2}


def test_a_state_that_says_it_stands_at_its_delivery_off_it_is_a_status_fault():
    c = tick_two(forward=False)
    c.handle(state(1, 1, 1, EAST, 2, status=int(Status.PICKUP), task=1, at_delivery=True))
    c.handle(state(2, 1, 3, NORTH, 2))
    assert faults(c) == [(1, 2, "status")] and c.live == {2}
    assert "delivered" in c.fault_handler.faults[0].detail


def test_a_state_that_denies_standing_at_its_delivery_is_a_status_fault():
    # held directly to the books: carrying task 1 on its delivery cell, yet "not at the delivery"
    c = CoordinatorBrain(TWO, layout=LAYOUT, audit=True)
    grid, audit = c.grid, c.auditor
    task = TaskRecord(1, grid.cell(3, 1), grid.cell(3, 3), 0, agent=1, picked=1)
    here = route(1, 4, 3, 3, 3, NORTH, tick=3)
    honest = state(1, 3, 3, NORTH, 3, status=int(Status.CARRY), task=1, version=4, at_delivery=True)
    assert audit.check_state(honest, here, task, Status.CARRY) is None
    lie = state(1, 3, 3, NORTH, 3, status=int(Status.CARRY), task=1, version=4, at_delivery=False)
    assert audit.check_state(lie, here, task, Status.CARRY)[0] == "status"


def test_a_balance_the_ledger_does_not_have_is_a_balance_fault():
    c = tick_two(forward=False)
    c.handle(state(1, 1, 1, EAST, 2, status=int(Status.PICKUP), task=1, balance=21.0))
    c.handle(state(2, 1, 3, NORTH, 2))
    assert faults(c) == [(1, 2, "balance")]


def test_fewer_astar_calls_than_last_reported_is_a_calls_fault():
    c = tick_two(forward=False)
    c.state.last_calls[1] = 5
    c.handle(state(1, 1, 1, EAST, 2, status=int(Status.PICKUP), task=1, astar_calls=4))
    c.handle(state(2, 1, 3, NORTH, 2))
    assert faults(c) == [(1, 2, "calls")]


def test_an_ack_with_a_shorter_pickup_time_than_the_pose_gives_is_an_ack_fault():
    c = CoordinatorBrain(TWO, layout=LAYOUT, audit=True)
    c.start()
    c.handle(route(1, 1, 0, 1, 1, EAST))
    c.handle(route(2, 1, 0, 1, 3, NORTH))
    c.handle(state(1, 1, 1, EAST, 1))
    c.handle(state(2, 1, 3, NORTH, 1))
    grid = c.grid
    honest = min_time(grid, grid.cell(1, 1), EAST, grid.cell(3, 1))
    c.handle(say(m.AssignAck, sender=1, task=1, status=int(Status.PICKUP), min_pickup=honest - 1, picked=False,
                 min_task=0))
    assert faults(c) == [(1, 1, "ack")] and c.live == {2}


def test_a_turn_that_hides_a_message_it_sent_is_a_turn_fault():
    # the next Tick's count would leave agent 2 short of the Restore it was sent
    c = planning()
    c.handle(say(m.Restore, sender=1, to=2, version=1, actions=[]))
    out = c.handle(done(1, 1, delivered=[]))
    assert faults(c) == [(1, 1, "turn")] and c.live == {2} and (ALL, "Gone") in kinds(out)


def test_a_turn_that_reports_a_message_not_yet_heard_is_booked_only_once_it_is():
    c = planning()
    assert c.handle(done(1, 1, delivered=[(2, 1)])) == [] and c.phase is Phase.PLANNING
    assert kinds(c.handle(say(m.Restore, sender=1, to=2, version=1, actions=[]))) == [(ALL, "Tick")]
    assert faults(c) == []


def test_a_levy_without_a_negotiation_and_a_decision_without_an_offer_are_faults():
    # a levy charges every agent, a decision moves Karma: neither on the word of its sender alone
    c = CoordinatorBrain(TWO, layout=LAYOUT, audit=True)
    audit = c.auditor
    audit.overhear(say(m.Levy, sender=1, tick=3, yielder=2, delta=4, round=0))
    audit.overhear(say(m.Decision, sender=2, tick=3, to=1, round=1, other_yields=True, coin=None, version=2,
                       payment=1.0))
    got = audit.close_tick(3, {1, 2})
    assert [(f.agent, f.tick, f.reason) for f in got] == [(1, 3, "levy"), (2, 3, "rule")]


# ====================================================================== the fault handling
THREE = SimConfig(policy="karma", grid=5, agents=3, ticks=10, seed=1)
#: agent 1 at (1, 1) facing east, its route two steps east; 2 at (1, 4); 3 at (5, 5)
PLACES = Layout(agents=((1, 1, EAST), (1, 4, EAST), (5, 5, NORTH)))


def placed() -> CoordinatorBrain:
    """A coordinator of :data:`PLACES` at tick 1, agent 1's route two cells east (from tick 1)."""
    c = CoordinatorBrain(THREE, layout=PLACES)
    c.start()
    st = c.state
    st.tick = st.pose_tick = 1
    for a, (x, y, h) in st.poses.items():
        st.trajectories[a] = route(a, 1, 1, x, y, h, [F, F] if a == 1 else [])
    return c


def task(c: CoordinatorBrain, tid: int, pickup, delivery, agent=None, picked=None) -> TaskRecord:
    grid = c.grid
    rec = TaskRecord(tid, grid.cell(*pickup), grid.cell(*delivery), 0, agent=agent, assigned=None if agent is None
                     else 0, picked=picked)
    c.state.tasks.append(rec)
    c.books.by_id[tid] = rec
    if agent is not None:
        c.state.status[agent] = Status.PICKUP if picked is None else Status.CARRY
    return rec


def xy(c, cells):
    return sorted(c.grid.xy(k) for k in cells)


def test_a_stopped_robot_blocks_its_cell_and_the_next_of_its_route_and_says_so_in_a_gone():
    c = placed()
    out = c.fault_handler.take_out(1)
    assert xy(c, c.state.ghost_cells) == [(1, 1), (2, 1)] and set(c.state.ghost_cells.values()) == {1}
    (dest, gone), = [(d, x) for d, x in out if type(x) is m.Gone]
    assert dest == ALL and gone.agent == 1 and sorted(gone.cells) == [(1, 1), (2, 1)]
    assert c.live == {2, 3} and c.state.stopped == [[1, 1]] and c.state.freeze


def test_a_next_cell_another_robot_stands_on_is_not_blocked():
    c = placed()
    c.state.poses[2] = (2, 1, NORTH)
    c.fault_handler.take_out(1)
    assert xy(c, c.state.ghost_cells) == [(1, 1)]


def test_a_stopped_robots_task_it_drove_to_goes_back_and_the_one_it_carried_is_lost():
    c = placed()
    driving = task(c, 1, (4, 4), (5, 4), agent=1)
    carried = task(c, 2, (3, 3), (4, 3), agent=1, picked=1)
    c.fault_handler.take_out(1)
    assert c.this_tick.events == [TaskEvent("returned", 1, 1), TaskEvent("lost", 2, 1)]
    assert driving in c.state.tasks and driving.agent is None and driving.assigned is None
    assert carried not in c.state.tasks and carried.lost and c.books.lost == [carried] == c.this_tick.lost


@pytest.mark.parametrize("blocked", [(1, 1), (2, 1)])
def test_a_task_whose_delivery_a_stopped_robot_blocks_is_cancelled_or_lost_and_its_robot_released(blocked):
    c = placed()
    to_pickup = task(c, 1, (4, 4), blocked, agent=2)
    carried = task(c, 2, (3, 3), blocked, agent=3, picked=1)
    out = c.fault_handler.take_out(1)
    assert c.this_tick.events == [TaskEvent("cancelled", 1, 2), TaskEvent("lost", 2, 3)]
    assert c.state.tasks == [] and c.books.lost == [carried] and not to_pickup.lost
    assert [(d, x.task) for d, x in out if type(x) is m.Release] == [(2, 1), (3, 2)]
    assert c.state.status[2] == c.state.status[3] == Status.IDLE


def events(c: CoordinatorBrain) -> list[TaskEvent]:
    """The task events of the run so far, the tick under way's included."""
    return [e for r in c.books.records for e in r.tasks] + c.this_tick.events


def finish_turns(c: CoordinatorBrain, out) -> list:
    """Answer every Turn in ``out`` (and in what the answers bring) with an empty PlanDone; the rest."""
    rest = []
    while out:
        dest, x = out.pop(0)
        if type(x) is m.Turn:
            out.extend(c.handle(say(m.PlanDone, sender=dest, tick=c.tick, agent=dest, route_len=0, versions=[],
                                    negotiations=[], restores=[], cases={})))
        else:
            rest.append((dest, x))
    return rest


def test_a_task_cancelled_while_its_ack_is_awaited_is_not_booked_and_its_robot_stays_idle():
    # Tick 1 hands task 1 to agent 1 and task 2, delivered on agent 1's cell, to agent 2. Agent 1
    # lies in its AssignAck: it is stopped, its cell blocked, task 2 cancelled and agent 2 released.
    # Agent 2's honest AssignAck, sent before the Release reached it, must not bring task 2 back:
    # booked, it set agent 2's status back to "driving to a pickup", and the audit took out agent 2,
    # idle as told, for the status of a task it no longer had.
    cfg = SimConfig(policy="karma", grid=5, agents=2, ticks=5, seed=1)
    c = CoordinatorBrain(cfg, layout=Layout(agents=((1, 1, EAST), (1, 4, EAST)),
                                            tasks=(((3, 3), (4, 4)), ((3, 4), (1, 1)))), audit=True)
    grid = c.grid
    c.start()
    c.handle(route(1, 1, 0, 1, 1, EAST))
    c.handle(route(2, 1, 0, 1, 4, EAST))
    c.handle(state(1, 1, 1, EAST, 1))
    assert [(d, x.task) for d, x in c.handle(state(2, 1, 4, EAST, 1))] == [(1, 1), (2, 2)]
    out = c.handle(say(m.AssignAck, sender=1, task=1, status=int(Status.PICKUP), min_pickup=0, picked=False,
                       min_task=0))
    assert faults(c) == [(1, 1, "ack")] and TaskEvent("cancelled", 2, 2) in events(c)
    out += c.handle(say(m.AssignAck, sender=2, task=2, status=int(Status.PICKUP), picked=False, min_task=0,
                        min_pickup=min_time(grid, grid.cell(1, 4), EAST, grid.cell(3, 4))))
    assert [e.kind for e in events(c) if e.task == 2] == ["spawned", "cancelled"]
    assert c.state.status[2] == Status.IDLE
    finish_turns(c, out)
    assert c.tick == 2 and c.phase is Phase.STATES
    c.handle(state(2, 1, 4, EAST, 2))  # idle, as its Release told it
    assert faults(c) == [(1, 1, "ack")] and c.live == {2}


def test_a_task_whose_pickup_a_stopped_robot_blocks_is_cancelled_even_unassigned():
    c = placed()
    task(c, 1, (2, 1), (4, 4))
    c.fault_handler.take_out(1)
    assert c.this_tick.events == [TaskEvent("cancelled", 1, None)] and c.state.tasks == []


def test_the_interlock_stops_a_route_into_a_stopped_robots_cell():
    c = placed()
    del c.state.trajectories[1]
    c.state.live.discard(3)
    c.state.trajectories[2] = route(2, 2, 1, 1, 4, EAST, [F])
    assert c.fault_handler.interlock() is False  # (2, 4) is free
    c.state.ghost_cells[c.grid.cell(2, 4)] = 3
    assert c.fault_handler.interlock() is True and c.fault_handler.interlocks == 1


def test_the_interlock_stops_two_robots_meeting_or_swapping():
    c = placed()
    c.state.live.discard(3)
    c.state.poses[2] = (3, 1, 3)  # facing west, towards agent 1
    c.state.trajectories[2] = route(2, 2, 1, 3, 1, 3, [F])
    assert c.fault_handler.interlock() is True  # both into (2, 1)
    c.state.poses[2] = (2, 1, 3)
    c.state.trajectories[2] = route(2, 2, 1, 2, 1, 3, [F])
    assert c.fault_handler.interlock() is True  # a swap
    c.state.trajectories[2] = route(2, 2, 1, 2, 1, 3, [])
    c.state.trajectories[1] = route(1, 2, 1, 1, 1, EAST, [])
    assert c.fault_handler.interlock() is False and c.fault_handler.interlocks == 2


def test_a_move_into_a_stopped_robots_cell_is_a_collision_with_it_on_record():
    c = placed()
    c.state.ghost_cells[c.grid.cell(2, 1)] = 3
    c.state.live.discard(3)
    c.fault_handler.check_moves({1: (2, 1, EAST), 2: (1, 4, EAST)})
    assert [(v.kind, v.agents, (v.x, v.y)) for v in c.books.violations] == [("vertex", [3, 1], (2, 1))]


# ====================================================================== the journal
HEADER = b'{"type":"header","run":"r1","world":"w","config":{}}\n'


def entry(tick: int) -> Entry:
    return Entry(TickRecord(tick, [], [], [], [], [], []), [], [], CoordinatorState(tick=tick))


@pytest.mark.parametrize("ticks, wrong", [((1, 1), "tick 1 where tick 2"), ((1, 2, 1), "tick 1 where tick 3"),
                                          ((1, 3), "tick 3 where tick 2"), ((2,), "tick 2 where tick 1")])
def test_a_journal_refuses_a_repeated_earlier_or_skipped_tick(tmp_path, ticks, wrong):
    path = str(tmp_path / "j.jsonl")
    w = JournalWriter.begin(path, Header(RUN, WORLD, {}))
    for t in ticks:
        w.write(entry(t))
    w.close()
    with pytest.raises(JournalError, match=wrong):
        load(path)


def test_a_journal_whose_header_names_no_run_is_refused(tmp_path):
    # resumed, it would have run under a new random id that none of the run's agents carries
    path = str(tmp_path / "j.jsonl")
    JournalWriter.begin(path, Header("", WORLD, {})).close()
    with pytest.raises(JournalError, match="line 1: a header without a run id"):
        load(path)


@pytest.mark.parametrize("content, error", [
    (HEADER * 2, "line 2: a second header"),
    (b"\n" + HEADER, "line 1: "),  # an empty line is damage, not a torn write: only the last line can be torn
])
def test_a_journal_damaged_before_its_end_says_where(tmp_path, content, error):
    path = tmp_path / "j.jsonl"
    path.write_bytes(content)
    with pytest.raises(JournalError, match=error):
        load(str(path))


def test_a_journal_that_is_no_file_or_missing_says_why(tmp_path):
    with pytest.raises(JournalError, match="is not a regular file"):
        load(str(tmp_path))
    with pytest.raises(JournalError, match="cannot read the journal .*: No such file or directory"):
        load(str(tmp_path / "nope.jsonl"))


def test_a_journal_of_consecutive_ticks_loads(tmp_path):
    # the counterpart: the entries themselves are fine
    path = str(tmp_path / "j.jsonl")
    w = JournalWriter.begin(path, Header(RUN, WORLD, {}))
    for t in (1, 2, 3):
        w.write(entry(t))
    w.close()
    assert [e.record.tick for e in load(path).entries] == [1, 2, 3]


# ====================================================================== the right of way
def test_a_robot_claims_its_way_exactly_when_it_has_come_no_closer_for_r_ticks():
    grid = CoordinatorBrain(THREE, layout=PLACES).grid
    poses = {1: (grid.cell(1, 1), EAST)}
    goal = {1: grid.cell(4, 1)}
    way = (grid.cell(2, 1), grid.cell(3, 1), grid.cell(4, 1))
    assert claims(grid, poses, goal, {1: 6}, set(), tick=10, after=4) == {1: way}
    assert claims(grid, poses, goal, {1: 7}, set(), tick=10, after=4) == {}


def test_the_tick_after_r_ticks_without_progress_carries_the_claim():
    # came closer at tick 5, then stood in ticks 6, 7 and 8: the Tick of tick 9 is the first to name its claim
    c = CoordinatorBrain(replace(THREE, right_of_way=3), layout=PLACES)
    c.start()
    grid, st = c.grid, c.state
    rec = task(c, 1, (4, 1), (4, 4), agent=1)
    st.progress[1] = [rec.id, 0, min_time(grid, grid.cell(1, 1), EAST, rec.pickup), 5]
    way = [m.Claim(1, [(2, 1), (3, 1), (4, 1)])]
    assert [c.desk.claims(t) for t in (8, 9, 10)] == [[], way, way]
