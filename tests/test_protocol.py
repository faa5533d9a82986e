"""The wire contract: round trips, and one well-defined error for anything malformed."""

from __future__ import annotations

import msgspec
import pytest

from engine.results import NegotiationRecord
from protocol import messages as m
from protocol.codec import ProtocolError, decode, encode

SAMPLES = [
    m.Start(tick=0, sender=0, config={"grid": 5}, poses=[m.AgentPose(1, 2, 3, 1)]),
    m.Tick(tick=4, sender=0, run="r1", seq=9),
    m.State(tick=4, sender=3, x=1, y=2, heading=3, status=2, task=7, remaining=5, balance=20.0,
            version=4, at_delivery=True, picked=None, min_task=0, astar_calls=12),
    m.Trajectory(tick=4, sender=3, agent=3, version=5, t0=4, x=1, y=2, heading=0, actions=[3, 3, 1, 0]),
    m.Offer(tick=4, sender=3, to=5, round=2, actions=[3], delta_i=None, balance=11.0, versions=[(3, 5), (5, 2)]),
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


def test_another_protocol_version_is_rejected():
    data = msgspec.msgpack.encode({"type": "Tick", "tick": 1, "sender": 0, "v": 99})
    with pytest.raises(ProtocolError, match="version"):
        decode(data)
