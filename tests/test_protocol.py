"""The wire contract: round trips, and one well-defined error for anything malformed."""

from __future__ import annotations

import msgspec
import pytest

from karma_dmapf.engine.results import NegotiationRecord
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import Refusals
from karma_dmapf.protocol.codec import ProtocolError, decode, encode
from karma_dmapf.protocol.gate import Counters, Gate
from karma_dmapf.protocol.messages import PROTOCOL_VERSION

SAMPLES = [
    m.Start(tick=0, sender=0, config={"grid": 5}, poses=[m.AgentPose(1, 2, 3, 1)]),
    m.Tick(tick=4, sender=0, run="r1", seq=9),
    m.State(tick=4, sender=3, x=1, y=2, heading=3, status=2, task=7, remaining=5, balance=20.0,
            version=4, at_delivery=True, picked=None, min_task=0, astar_calls=12),
    m.Trajectory(tick=4, sender=3, agent=3, version=5, t0=4, x=1, y=2, heading=0, actions=[3, 3, 1, 0]),
    m.Offer(tick=4, sender=3, to=5, round=2, actions=[3], delta_i=None, balance=11.0, versions=[0, 0, 5, 0, 2]),
    m.Bid(tick=4, sender=5, to=3, round=2, delta_j=-1, has_alternative=True, alternative=[0, 3], idle=False,
          balance=9.0),
    m.Decision(tick=4, sender=3, to=5, round=2, other_yields=True, coin=None, version=3, payment=2.0),
    m.Restore(tick=4, sender=3, to=5, version=4, actions=[]),
    m.PlanDone(tick=4, sender=3, agent=3, route_len=6, versions=[(3, 6)], restores=[5], cases={"x": 1},
               negotiations=[NegotiationRecord(3, 5, 2, None, -1, True, False, None, True, 2.0)]),
    m.End(tick=100, sender=0),
    m.Report(tick=100, sender=2, astar_calls=5, balance=20.0),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=[type(s).__name__ for s in SAMPLES])
def test_round_trip(msg):
    assert decode(encode(msg)) == msg


@pytest.mark.parametrize("data", [
    b"",
    b"\xc1\xc1\xc1",
    b"garbage that is not msgpack",
    msgspec.msgpack.encode({"type": "Nope", "tick": 1, "sender": 0}),
    msgspec.msgpack.encode({"type": "Tick", "tick": "one", "sender": 0}),
    msgspec.msgpack.encode({"type": "Tick", "sender": 0}),
    msgspec.msgpack.encode([1, 2, 3]),
    msgspec.msgpack.encode({"type": "State", "tick": 1, "sender": 2, "x": 1}),
])
def test_malformed_input_raises_the_one_protocol_error(data):
    with pytest.raises(ProtocolError):
        decode(data)


@pytest.mark.parametrize("version", [0, PROTOCOL_VERSION - 1, PROTOCOL_VERSION + 1, 99])
def test_another_protocol_version_is_rejected(version):
    data = msgspec.msgpack.encode({"type": "Tick", "tick": 1, "sender": 0, "v": version})
    with pytest.raises(ProtocolError, match="version"):
        decode(data)
    assert decode(msgspec.msgpack.encode({"type": "Tick", "tick": 1, "sender": 0, "v": PROTOCOL_VERSION})).tick == 1


def _gate(me: int = 2):
    return Gate("w", me, Counters(), Refusals(f"agent-{me}"))


def test_the_gate_lets_a_message_through_once():
    gate = _gate()
    msg = m.Tick(tick=4, sender=0, run="r1", seq=9)
    data, key = encode(msg), keys.outbox("w", 0, m.ALL)
    assert gate.admit(key, data, "r1") == msg
    assert gate.admit(key, data, "r1") is None  # the same bytes again: a repeat
    assert gate.counters.duplicates == 1
    # another message that merely reuses the number is no repeat (a forger cannot silence real ones)
    other = m.Tick(tick=5, sender=0, run="r1", seq=9)
    assert gate.admit(key, encode(other), "r1") == other
    assert gate.counters.by_type == {"Tick": 2} and gate.counters.rejected == 0
    # every message counted once as received, with its bytes, whatever became of it
    assert gate.counters.received == 3 and gate.counters.bytes_received == 2 * len(data) + len(encode(other))


def test_the_gate_drops_other_runs_and_refuses_what_the_key_contradicts():
    gate = _gate()
    tick = m.Tick(tick=4, sender=0, run="r1", seq=9)
    assert gate.admit(keys.outbox("w", 0, m.ALL), encode(tick), "r2") is None
    assert gate.counters.foreign == 1 and gate.counters.rejected == 0
    # the coordinator's Tick on agent 3's key: agent 3 speaking in the coordinator's name
    assert gate.admit(keys.outbox("w", 3, m.ALL), encode(tick), "r1") is None
    assert gate.counters.rejected == 1 and "key" in next(iter(gate.refusals.counts))
    assert gate.admit(keys.outbox("w", 0, m.ALL), b"\x00garbage", "r1") is None
    assert gate.counters.rejected == 2


def test_the_gate_tells_its_own_echo_from_a_message_forged_in_its_name():
    gate = _gate(me=2)
    mine = m.Report(tick=9, sender=2, run="r1", seq=4, astar_calls=1, balance=3.0)
    data, key = encode(mine), keys.outbox("w", 2, m.ALL)
    gate.sent(data)
    assert gate.admit(key, data, "r1") is None and gate.counters.echoes == 1
    forged = m.Report(tick=9, sender=2, run="r1", seq=5, astar_calls=1, balance=1e6)
    assert gate.admit(key, encode(forged), "r1") is None
    assert gate.counters.rejected == 1 and "impersonation" in next(iter(gate.refusals.counts))


def test_the_gate_refuses_what_was_meant_for_another_unless_it_overhears_a_negotiation():
    coord = _gate(me=m.COORDINATOR)
    state = m.State(tick=4, sender=2, run="r1", seq=3, x=1, y=1, heading=0, status=0, task=None, remaining=0,
                    balance=1.0, version=1, at_delivery=False, picked=None, min_task=0, astar_calls=0)
    assert coord.admit(keys.outbox("w", 2, 3), encode(state), "r1") is None  # a State to agent 3?
    assert "address" in next(iter(coord.refusals.counts))
    bid = m.Bid(tick=4, sender=2, run="r1", seq=4, to=3, round=1, delta_j=1, has_alternative=True,
                alternative=[0], idle=False, balance=1.0)
    assert coord.admit(keys.outbox("w", 2, 3), encode(bid), "r1") == bid  # the coordinator overhears bids
    wrong = m.Bid(tick=4, sender=2, run="r1", seq=5, to=4, round=1, delta_j=1, has_alternative=True,
                  alternative=[0], idle=False, balance=1.0)
    assert coord.admit(keys.outbox("w", 2, 3), encode(wrong), "r1") is None  # to 4, on the key to 3
    selfish = m.Bid(tick=4, sender=2, run="r1", seq=6, to=2, round=1, delta_j=1, has_alternative=True,
                    alternative=[0], idle=False, balance=1.0)
    assert coord.admit(keys.outbox("w", 2, 2), encode(selfish), "r1") is None
    assert coord.counters.rejected == 3


def test_the_duplicate_filter_forgets_the_oldest_beyond_its_window():
    from karma_dmapf.protocol.gate import Dedup

    d = Dedup(window=3)
    for seq in (1, 2, 3, 4):
        assert d.first_time(5, seq, b"x%d" % seq)
    assert not d.first_time(5, 4, b"x4")  # still remembered
    assert d.first_time(5, 1, b"x1")  # forgotten: the window holds the last three only
    assert d.first_time(6, 4, b"x4")  # another sender's numbers are its own
    assert d.first_time(5, 0, b"x0") and d.first_time(5, 0, b"x0")  # unsequenced: always passes
