"""No message ends a process: whatever a payload or a key holds, the gate refuses it, counts it and
goes on, with every table it keeps per sender bounded by the run's identities (issue 25, point 1)."""

from __future__ import annotations

import msgspec
import pytest

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import gate as gate_module
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import SENDS, Refusals, World, role
from karma_dmapf.protocol.codec import MAX_MESSAGE_BYTES, encode
from karma_dmapf.protocol.gate import EARLY_SENDERS, Counters, Gate

WORLD = "w"
CFG = SimConfig(grid=5, agents=10)


def gate(known: bool = True, me: int = 3) -> Gate:
    """A process's gate (agent 3 unless told), the run known or not yet."""
    g = Gate(WORLD, me, Counters(), Refusals(keys.identity(me)))
    if known:
        g.dims = World.of(CFG)
    return g


def start_with(config_bytes: bytes) -> bytes:
    """A Start whose config is the given msgpack bytes (built by hand: no encoder would nest so deep)."""
    data = msgspec.msgpack.encode({"type": "Start", "v": m.PROTOCOL_VERSION, "tick": 0, "sender": 0,
                                   "config": "HOLE", "poses": []})
    return data.replace(msgspec.msgpack.encode("HOLE"), config_bytes)


def refused(g: Gate, key: str, data: bytes, reason: str) -> None:
    before = g.counters.rejected
    assert g.admit(key, data, None) is None
    assert g.counters.rejected == before + 1
    assert any(k.endswith(f": {reason}") for k in g.refusals.counts), g.refusals.counts


@pytest.mark.parametrize("depth", [1_000, 200_000])
def test_a_start_nested_deep_is_refused_not_a_crash(depth):
    # a map of one key whose value is an array `depth` deep: msgspec used to raise RecursionError
    deep = b"\x81\xa1a" + b"\x91" * depth + b"\x01"
    refused(gate(known=False), keys.outbox(WORLD, 0, keys.ALL), start_with(deep), "decode")


def test_a_start_carries_scalars_only_and_short_names():
    ok = m.Start(tick=0, sender=0, config=CFG.to_dict(), poses=[])
    assert gate(known=False).admit(keys.outbox(WORLD, 0, keys.ALL), encode(ok), None) == ok
    for cfg in ({"grid": [5]}, {"x" * 65: 1}, {str(k): k for k in range(65)}):
        refused(gate(known=False), keys.outbox(WORLD, 0, keys.ALL), start_with(msgspec.msgpack.encode(cfg)), "decode")


def test_a_report_cannot_grow_the_result_with_long_or_many_names():
    key = keys.outbox(WORLD, 2, keys.COORDINATOR)
    for wire in ({"k" * 10_000: 1}, {f"refused {k}": 1 for k in range(100)}):
        data = msgspec.msgpack.encode({"type": "Report", "v": m.PROTOCOL_VERSION, "tick": 0, "sender": 2,
                                       "astar_calls": 1, "balance": 20.0, "wire": wire})
        refused(gate(me=keys.COORDINATOR), key, data, "decode")


def test_a_message_too_large_is_refused_before_it_is_parsed(monkeypatch):
    from karma_dmapf.protocol import codec

    class Spy:
        calls = 0

        def decode(self, data):
            Spy.calls += 1
            raise AssertionError("parsed")

    monkeypatch.setattr(codec, "_decoder", Spy())
    refused(gate(), keys.outbox(WORLD, 2, 3), b"\x00" * (MAX_MESSAGE_BYTES + 1), "decode")
    assert Spy.calls == 0


def test_a_key_of_no_identity_of_the_run_is_refused_before_decoding(monkeypatch):
    decoded = []
    monkeypatch.setattr(gate_module, "decode", lambda data: decoded.append(data))
    g = gate()
    tick = encode(m.Tick(tick=1, sender=0))
    for key in (f"karma/{WORLD}/viewer/all", f"karma/{WORLD}/agent-11/all", f"karma/{WORLD}/agent-99999999/to/agent-3",
                "karma/other/coordinator/all", "karma/" + "x" * 300):
        refused(g, key, tick, "key")
    assert decoded == []
    # before the run is known, ids up to EARLY_SENDERS may write (their early routes are kept)
    early = gate(known=False)
    refused(early, f"karma/{WORLD}/agent-{EARLY_SENDERS + 1}/all", tick, "key")


def test_invented_senders_add_no_table_entries():
    g = gate()
    for k in range(20_000):
        sender = 1_000_000 + k
        data = encode(m.Trajectory(tick=1, sender=sender, agent=sender, version=1, t0=1, x=1, y=1, heading=0,
                                   actions=[], seq=k + 1))
        g.admit(keys.outbox(WORLD, sender, keys.ALL), data, None)
    assert g.counters.rejected == 20_000
    assert len(g.refusals.counts) == 1 and len(g.refusals._told) == 1
    assert len(g.dedup._seen) == 0


def test_an_exception_anywhere_in_admission_is_contained_and_counted(monkeypatch):
    def boom(*_):
        raise RecursionError("a check that blew up")

    monkeypatch.setattr(gate_module, "problem", boom)
    g = gate()
    data = encode(m.Tick(tick=1, sender=0, seq=1))
    refused(g, keys.outbox(WORLD, 0, keys.ALL), data, "error")
    monkeypatch.undo()
    assert g.admit(keys.outbox(WORLD, 0, keys.ALL), encode(m.Tick(tick=1, sender=0, seq=2)), None) is not None


def test_an_agent_under_attack_still_reports_within_a_reports_bounds():
    """An agent that refused thousands of kinds of forgery sends a Report the gate admits."""
    from types import SimpleNamespace

    from karma_dmapf.agent.runtime import AgentRuntime

    refusals = Refusals("agent 2")
    for k in range(500):
        refusals.refuse("Trajectory", k % 11, f"reason{k}" + "x" * 80)
    fake = SimpleNamespace(link=SimpleNamespace(counters=Counters(), refusals=refusals), brain=None, bid_timeouts=0,
                           slow_partners=0)
    wire = AgentRuntime.wire_stats(fake)
    assert sum(v for k, v in wire.items() if k.startswith("refused")) == 500
    report = m.Report(tick=9, sender=2, astar_calls=1, balance=20.0, wire=wire, seq=1)
    assert gate(me=keys.COORDINATOR).admit(keys.outbox(WORLD, 2, keys.COORDINATOR), encode(report), None) == report


def test_an_agents_report_is_its_word_apart_from_the_coordinators_accounts():
    """A lying Report (10**15 bid timeouts, invented refusal lines) adds nothing to the result's
    rejected table, is capped, and is marked as the agent's own word."""
    from types import SimpleNamespace

    from karma_dmapf.coordinator.runtime import SELF_REPORTED_CAP, CoordinatorRuntime
    from karma_dmapf.sim.run import simulate

    result = simulate(SimConfig(grid=5, agents=3, ticks=5))
    lie = m.Report(tick=5, sender=2, astar_calls=1, balance=20.0,
                   wire={"bid timeouts": 10**15, "refused Decision from 1: forged": 10**15})
    fake = SimpleNamespace(brain=SimpleNamespace(result=result, reports={2: lie}, ids=[1, 2, 3],
                                                 state=SimpleNamespace(last_calls={1: 7, 3: 10**12})),
                           link=SimpleNamespace(counters=Counters(), refusals=Refusals("coordinator")),
                           turn_timeouts=0, routes_overdue=0, phase_seconds={}, hub_outages=0)
    out = CoordinatorRuntime._result(fake, 0.0)
    assert out.rejected == {} and out.departures["rejected messages"] == 0
    # (and every agent's A* searches, which only it can count: its word, capped)
    assert out.self_reported == {"1": {"A* calls": 7},
                                 "2": {"bid timeouts": SELF_REPORTED_CAP,
                                       "refused Decision from 1: forged": SELF_REPORTED_CAP, "A* calls": 1},
                                 "3": {"A* calls": SELF_REPORTED_CAP}}
    assert out.departures["bid timeouts (self-reported)"] == SELF_REPORTED_CAP and "bid timeouts" not in out.departures
    assert out.departures["rejected messages (self-reported)"] == SELF_REPORTED_CAP and out.departed
    assert out.row()["self_reported"] == out.self_reported


# ---------------------------------------------------------------------- kinds per role and channel
# What each role sends on each channel of its prefix (protocol.checks.SENDS) is read from the key
# before the payload: a key that carries nothing of its writer's role is refused unread, and a
# payload is decoded as one of its key's kinds only, so a forbidden kind is never built.

ALL_KINDS = list(m.AnyMessage.__args__)


def route_key(role: str, channel: str) -> tuple[str, int, int]:
    """(a key of that role and channel, the writer it names, a receiver the key reaches)."""
    named = keys.COORDINATOR if role == "coordinator" else 2
    prefix = keys.prefix(WORLD, keys.identity(named))
    if channel == "to/coordinator":
        return f"{prefix}/to/coordinator", named, keys.COORDINATOR
    if channel == "to/agent":
        return f"{prefix}/to/agent-3", named, 3
    return f"{prefix}/{channel}", named, 3


def header_only(kind: str, sender: int) -> bytes:
    """A message of ``kind`` with the header and none of its own fields: no decoder could build it."""
    return msgspec.msgpack.encode({"type": kind, "v": m.PROTOCOL_VERSION, "tick": 1, "sender": sender, "seq": 7})


@pytest.mark.parametrize("route", sorted(SENDS), ids="-".join)
def test_a_kind_its_key_does_not_carry_is_refused_for_its_kind_before_it_is_built(route):
    key, named, me = route_key(*route)
    forbidden = [k for k in ALL_KINDS if k not in SENDS[route]]
    assert forbidden
    for kind in forbidden:
        g = gate(me=me)
        refused(g, key, header_only(kind.__name__, named), "kind")
        assert set(g.refusals.counts) == {f"{kind.__name__} from {named}: kind"}
    for kind in SENDS[route]:  # its own kinds are built: admitted, or refused for their missing fields
        g = gate(me=me)
        msg = g.admit(key, header_only(kind.__name__, named), None)
        assert type(msg) is kind or set(g.refusals.counts) == {f"? from {named}: decode"}, g.refusals.counts


@pytest.mark.parametrize("key, msg", [
    (keys.outbox(WORLD, 2, keys.ALL), m.Tick(tick=1, sender=2, seq=1)),  # an agent's Tick on its broadcasts
    (keys.outbox(WORLD, 2, keys.ALL), m.Report(tick=1, sender=2, seq=1, astar_calls=1, balance=20.0)),
    (keys.outbox(WORLD, 2, keys.COORDINATOR),
     m.Trajectory(tick=1, sender=2, seq=1, agent=2, version=1, t0=1, x=1, y=1, heading=0, actions=[])),
    (keys.outbox(WORLD, 2, 3), m.State(tick=1, sender=2, seq=1, x=1, y=1, heading=0, status=0, task=None,
                                       remaining=0, balance=1.0, version=1)),
    (keys.outbox(WORLD, 0, 3), m.Start(tick=0, sender=0, seq=1, config={}, poses=[])),
    (keys.outbox(WORLD, 0, keys.ALL), m.Assign(tick=1, sender=0, seq=1, agent=3, task=1, pickup_x=1, pickup_y=1,
                                               delivery_x=2, delivery_y=2)),
    (keys.trajectory(WORLD, 2), m.Levy(tick=1, sender=2, seq=1, yielder=2, delta=1, round=1)),
    (keys.start(WORLD), m.Tick(tick=1, sender=0, seq=1)),
])
def test_a_whole_message_of_a_kind_its_key_does_not_carry_is_refused_for_its_kind(key, msg):
    g = gate(me=3 if keys.receiver_of(WORLD, key) != keys.COORDINATOR else keys.COORDINATOR)
    refused(g, key, encode(msg), "kind")


def test_a_key_that_carries_nothing_of_its_writer_is_refused_unread(monkeypatch):
    decoded = []
    monkeypatch.setattr(gate_module, "decode", lambda data, only=None: decoded.append(data))
    traj = encode(m.Trajectory(tick=1, sender=2, agent=2, version=1, t0=1, x=1, y=1, heading=0, actions=[], seq=1))
    tick = encode(m.Tick(tick=1, sender=0, seq=1))
    for key, data in [(f"karma/{WORLD}/agent-2/{c}", traj) for c in ("start", "events", "history", "alive")] + [
            (f"karma/{WORLD}/coordinator/{c}", tick) for c in ("events", "history", "alive", "traj")] + [
            (f"karma/{WORLD}/coordinator/to/coordinator", tick), (f"karma/{WORLD}/agent-2/to/viewer", traj),
            (f"karma/{WORLD}/agent-2/to/hub", traj), (f"karma/{WORLD}/agent-2/all/more", traj),
            (f"karma/{WORLD}/agent-2/to/agent-3/more", traj), (f"karma/{WORLD}/agent-2/to", traj),
            (f"karma/{WORLD}/agent-2", traj), (f"karma/{WORLD}/agent-2/somewhere", traj)]:
        g = gate()
        refused(g, key, data, "key")
    assert decoded == []


def test_a_forbidden_kind_is_refused_as_a_decoded_one_would_be():
    """Another run's is dropped; one naming another sender than its key is refused for that (counted
    against the one it names if that is of the run, else -1); one in the receiver's own name is an
    impersonation; one overheard on another's key is not for this receiver."""
    key = keys.outbox(WORLD, 2, keys.ALL)
    g = gate()
    assert g.admit(key, encode(m.Tick(tick=1, sender=2, run="old", seq=1)), "new") is None
    assert g.counters.foreign == 1 and g.counters.rejected == 0
    refused(g, key, encode(m.Tick(tick=1, sender=0, seq=2)), "key")
    assert "Tick from 0: key" in g.refusals.counts
    refused(g, key, encode(m.Tick(tick=1, sender=10**6, seq=3)), "key")
    assert "Tick from -1: key" in g.refusals.counts
    refused(gate(me=2), key, encode(m.Tick(tick=1, sender=2, seq=4)), "impersonation")
    overheard = keys.outbox(WORLD, 2, 4)
    refused(gate(me=keys.COORDINATOR), overheard, encode(m.Tick(tick=1, sender=2, seq=5)), "address")


def test_a_message_naming_invented_senders_on_a_members_key_adds_no_table_entries():
    g = gate(me=keys.COORDINATOR)
    key = keys.outbox(WORLD, 2, keys.COORDINATOR)
    for k in range(5_000):
        g.admit(key, encode(m.State(tick=1, sender=1_000_000 + k, seq=k + 1, x=1, y=1, heading=0, status=0,
                                    task=None, remaining=0, balance=1.0, version=1)), None)
    assert g.counters.rejected == 5_000 and set(g.refusals.counts) == {"State from -1: key"}


def test_the_kinds_per_role_and_channel_are_what_runs_send(monkeypatch):
    """Every message of wire runs (stops, levies, an auditing coordinator overhearing negotiations)
    comes on a key whose role and channel carry its kind, and every kind of the table but a
    Restore (a failed turn) and the queryables' answers is sent in them."""
    import logging

    from karma_dmapf.sim.run import simulate

    seen = set()
    admit = Gate._admit

    def spy(self, key, data, run):
        msg = admit(self, key, data, run)
        if msg is not None:
            seen.add((role(msg.sender), keys.channel_of(self.world, key), type(msg)))
        return msg

    monkeypatch.setattr(Gate, "_admit", spy)
    logging.disable(logging.WARNING)
    try:
        simulate(SimConfig(policy="karma", grid=5, agents=8, ticks=60, seed=3, payment="society"), wire=True,
                 stops={20: [2]}, audit=True)
        simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=60, seed=4), wire=True)
    finally:
        logging.disable(logging.NOTSET)
    table = {(r, c, k) for (r, c), kinds in SENDS.items() for k in kinds}
    assert seen <= table
    assert table - seen == {("agent", "to/agent", m.Restore), ("agent", "traj", m.Trajectory),
                            ("coordinator", "start", m.Start)}
