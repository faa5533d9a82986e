"""Every field check of the admission checks, one at a time: a message a real run sent passes,
and the same message with one field out of range is refused (the mutation run found that the
brains' own checks hid the loss of single field checks from every other test)."""

from __future__ import annotations

import math

import msgspec
import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import World, problem
from karma_dmapf.sim.run import simulate

CFG = SimConfig(policy="karma", grid=5, agents=6, ticks=40, seed=3, payment="society")  # society: levies too
W = World.of(CFG)
NAN, BIG = math.nan, 10**9


@pytest.fixture(scope="module")
def samples() -> dict[type, m.Message]:
    """One message of each kind as a run sent it (a turn with negotiations for PlanDone)."""
    seen: dict[type, m.Message] = {}

    def keep(msg):
        kind = type(msg)
        if kind is m.PlanDone and not msg.negotiations:
            return
        if kind is m.Turn and not msg.versions:
            return
        seen.setdefault(kind, msg)

    class Sink:
        on_message = staticmethod(keep)

        def on_record(self, rec):
            pass

        def finish(self):
            pass

    simulate(CFG, sink=Sink())
    return seen


def bad_negotiation(n, **change):
    return [msgspec.structs.replace(n, **change)]


# (kind, field, a value that must be refused); ``None`` as the value builder's input is the sample
CASES = [
    (m.Start, "poses", lambda s: s.poses[:-1]),
    (m.Start, "poses", lambda s: [msgspec.structs.replace(s.poses[0], x=99)] + s.poses[1:]),
    (m.Start, "poses", lambda s: [msgspec.structs.replace(s.poses[0], heading=4)] + s.poses[1:]),
    (m.Tick, "expect", lambda s: [1] * (CFG.agents + 1)),
    (m.Tick, "expect", lambda s: [-1] + [0] * (CFG.agents - 1)),
    (m.Tick, "claims", lambda s: [m.Claim(7, [(1, 1)])]), (m.Tick, "claims", lambda s: [m.Claim(1, [])]),
    (m.Tick, "claims", lambda s: [m.Claim(1, [(1, 1), (1, 2), (1, 3), (1, 4)])]),
    (m.Tick, "claims", lambda s: [m.Claim(1, [(1, 7)])]),
    (m.Tick, "claims", lambda s: [m.Claim(1, [(1, 1)]), m.Claim(1, [(1, 2)])]),
    (m.Tick, "claims", lambda s: [m.Claim(1, [(1, 1), (1, 1)])]),
    (m.Tick, "claims", lambda s: [m.Claim(1, [(1, 1)]), m.Claim(2, [(1, 1)])]),
    (m.State, "x", lambda s: 7), (m.State, "y", lambda s: -1), (m.State, "heading", lambda s: 4),
    (m.State, "status", lambda s: 3), (m.State, "task", lambda s: 0), (m.State, "remaining", lambda s: 91),
    (m.State, "balance", lambda s: NAN), (m.State, "balance", lambda s: 1e12), (m.State, "version", lambda s: -1),
    (m.State, "min_task", lambda s: -1), (m.State, "picked", lambda s: 0), (m.State, "astar_calls", lambda s: -1),
    (m.Trajectory, "agent", lambda s: s.sender % CFG.agents + 1), (m.Trajectory, "version", lambda s: -1),
    (m.Trajectory, "t0", lambda s: 42), (m.Trajectory, "x", lambda s: -1), (m.Trajectory, "y", lambda s: 7),
    (m.Trajectory, "heading", lambda s: 5), (m.Trajectory, "actions", lambda s: [0] * 71),
    (m.Trajectory, "actions", lambda s: [4]),
    (m.Release, "agent", lambda s: 0), (m.Release, "task", lambda s: 0),
    (m.Assign, "agent", lambda s: 7), (m.Assign, "task", lambda s: 0), (m.Assign, "pickup_x", lambda s: -1),
    (m.Assign, "pickup_y", lambda s: 7), (m.Assign, "delivery_x", lambda s: 7), (m.Assign, "delivery_y", lambda s: -1),
    (m.AssignAck, "task", lambda s: 0), (m.AssignAck, "status", lambda s: 3),
    (m.AssignAck, "min_pickup", lambda s: -1), (m.AssignAck, "min_task", lambda s: BIG),
    (m.Turn, "agent", lambda s: 7), (m.Turn, "index", lambda s: 7), (m.Turn, "versions", lambda s: s.versions + [1]),
    (m.Turn, "versions", lambda s: [-1] + s.versions[1:]), (m.Turn, "expect", lambda s: [BIG] * CFG.agents),
    (m.Turn, "expect", lambda s: [0] * (CFG.agents - 1)),
    (m.PlanDone, "agent", lambda s: s.sender % CFG.agents + 1), (m.PlanDone, "route_len", lambda s: 71),
    (m.PlanDone, "versions", lambda s: [(0, 1)]), (m.PlanDone, "versions", lambda s: [(1, -1)]),
    (m.PlanDone, "versions", lambda s: [(-1, 1)]), (m.PlanDone, "versions", lambda s: [(1, 1)] * (CFG.agents + 1)),
    (m.PlanDone, "negotiations", lambda s: s.negotiations * (W.rounds + 1)),
    (m.PlanDone, "negotiations", lambda s: bad_negotiation(s.negotiations[0], planner=s.sender % CFG.agents + 1)),
    (m.PlanDone, "negotiations", lambda s: bad_negotiation(s.negotiations[0], other=7)),
    (m.PlanDone, "negotiations", lambda s: bad_negotiation(s.negotiations[0], round=-1)),
    (m.PlanDone, "negotiations", lambda s: bad_negotiation(s.negotiations[0], delta_i=BIG)),
    (m.PlanDone, "negotiations", lambda s: bad_negotiation(s.negotiations[0], delta_j=-BIG)),
    (m.PlanDone, "negotiations", lambda s: bad_negotiation(s.negotiations[0], payment=NAN)),
    (m.PlanDone, "restores", lambda s: [7]), (m.PlanDone, "restores", lambda s: [1] * (CFG.agents + 1)),
    (m.PlanDone, "cases", lambda s: {"x": -1}), (m.PlanDone, "cases", lambda s: {str(k): 1 for k in range(17)}),
    (m.PlanDone, "delivered", lambda s: [(7, 1)]),
    (m.Offer, "to", lambda s: 7), (m.Offer, "round", lambda s: -1), (m.Offer, "actions", lambda s: [4]),
    (m.Offer, "delta_i", lambda s: BIG), (m.Offer, "balance", lambda s: math.inf),
    (m.Offer, "versions", lambda s: s.versions[1:]),
    (m.Offer, "versions", lambda s: [BIG * 9] * CFG.agents), (m.Offer, "expect", lambda s: -1),
    (m.Bid, "to", lambda s: 7), (m.Bid, "round", lambda s: BIG), (m.Bid, "delta_j", lambda s: -BIG),
    (m.Bid, "alternative", lambda s: [5]), (m.Bid, "balance", lambda s: NAN),
    (m.Decision, "to", lambda s: 7), (m.Decision, "round", lambda s: -1), (m.Decision, "version", lambda s: -1),
    (m.Decision, "payment", lambda s: 1e12),
    (m.Levy, "yielder", lambda s: 7), (m.Levy, "delta", lambda s: BIG), (m.Levy, "round", lambda s: -1),
    (m.Report, "astar_calls", lambda s: -1), (m.Report, "balance", lambda s: NAN),
    (m.Report, "wire", lambda s: {"x": -1}), (m.Report, "wire", lambda s: {str(k): 1 for k in range(257)}),
]

GONE = m.Gone(tick=3, sender=0, seq=1, agent=2, cells=[(1, 1), (1, 2)])
GONE_CASES = [("agent", 7), ("cells", []), ("cells", [(1, 1)] * 3), ("cells", [(-1, 0)]), ("cells", [(1, 7)])]


def test_what_a_run_sends_passes(samples):
    assert set(samples) >= {kind for kind, _, _ in CASES}, "the run sent every kind the cases need"
    for kind, msg in samples.items():
        assert problem(msg, W, None) is None, kind.__name__
    assert problem(GONE, W, None) is None


@pytest.mark.parametrize("kind, field, value", CASES,
                         ids=[f"{k.__name__}.{f}-{i}" for i, (k, f, _) in enumerate(CASES)])
def test_one_field_out_of_range_is_refused(samples, kind, field, value):
    msg = samples[kind]
    bad = msgspec.structs.replace(msg, **{field: value(msg)})
    got = problem(bad, W, None)
    assert got is not None and got[0] == "field", f"{kind.__name__}.{field} = {getattr(bad, field)!r} let in"


@pytest.mark.parametrize("field, value", GONE_CASES)
def test_a_gone_with_a_field_out_of_range_is_refused(field, value):
    assert problem(msgspec.structs.replace(GONE, **{field: value}), W, None)[0] == "field"


def test_the_bounds_are_the_worlds(samples):
    # at the bound is in, one past it is out
    st = samples[m.State]
    assert problem(msgspec.structs.replace(st, remaining=W.depth), W, None) is None
    assert problem(msgspec.structs.replace(st, x=CFG.size - 1, y=CFG.size - 1), W, None) is None
    pd = samples[m.PlanDone]
    assert problem(msgspec.structs.replace(pd, negotiations=pd.negotiations[:1] * W.rounds), W, None) is None
    tr = samples[m.Trajectory]
    assert problem(msgspec.structs.replace(tr, actions=[0] * W.depth), W, None) is None
    claims = [m.Claim(a, [(1, a), (2, a), (CFG.size - 1, a)]) for a in range(1, CFG.agents + 1)]
    assert problem(msgspec.structs.replace(samples[m.Tick], claims=claims), W, None) is None
