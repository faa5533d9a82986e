"""Roles on the wire (issue 25, point 2): through a real secured hub, each identity writes exactly
the keys its processes write, and on each of them only the kinds its role sends there.

The hub enforces the keys (security/acl.py): every key a role never writes, under another's
prefix or its own, is tried with a valid certificate of that role and must not reach a
subscriber holding the coordinator's certificate (which reads everything), while the keys it
does write reach it. The hub cannot see kinds: every kind a role does not send on each of its
keys is published there through the hub, and the receiving process's gate must refuse it for its
kind (protocol/gate.py).
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import msgspec
import pytest
import zenoh

from karma_dmapf.cli.zenoh import zenoh_config
from karma_dmapf.coordinator.demo import World, command, free_port, wait_for_port
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import SENDS, Refusals
from karma_dmapf.protocol.checks import World as Dims
from karma_dmapf.protocol.codec import encode
from karma_dmapf.protocol.gate import Counters, Gate
from karma_dmapf.security.keystore import create

pytestmark = pytest.mark.processes

W = "roles"
EVERY = zenoh.ConsolidationMode.NONE  # every reply of a query, not the latest per key
CFG = SimConfig(grid=5, agents=3, ticks=40)


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


class Listener:
    """A session with the given identity's certificate, keeping what arrives on some keys."""

    def __init__(self, session: zenoh.Session, patterns: list[str]) -> None:
        self.session, self.got, self.lock = session, [], threading.Lock()
        for p in patterns:
            session.declare_subscriber(p, self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.kind)))

    def wait_for(self, payloads: set[bytes], timeout: float = 15.0) -> set[bytes]:
        """Wait until every one of ``payloads`` arrived (or the timeout); what arrived of them."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                seen = {data for _, data, _ in self.got}
            if payloads <= seen:
                break
            time.sleep(0.05)
        with self.lock:
            return {data for _, data, _ in self.got} & payloads


@pytest.fixture(scope="module")
def hub(tmp_path_factory):
    """A secured hub of a world of 3 agents and a way to open a session with any identity's certificate."""
    store = create(tmp_path_factory.mktemp("roles") / "keys", W, CFG.agents)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    w = World()
    sessions = []

    def open_as(name: str) -> zenoh.Session:
        args = argparse.Namespace(mode="client", multicast_scouting=False, no_gossip=False, listen=[],
                                  connect=[endpoint], lease_ms=None, cfg=[], keystore=str(store.root), world=W,
                                  insecure=False)
        s = zenoh.open(zenoh_config(args, identity=name))
        sessions.append(s)
        return s

    try:
        wait_for_port(port, w.start(command("karma-hub") + ["--listen", endpoint, "--world", W,
                                                            "--keystore", str(store.root)]))
        yield open_as
    finally:
        for s in sessions:
            s.close()
        w.stop()


def key(name: str, rest: str) -> str:
    return f"karma/{W}/{name}/{rest}"


#: Per identity: the keys it publishes on (they must arrive), and keys it never writes (they must not).
PUTS = {
    "coordinator": ["all", "to/agent-1", "events"],
    "agent-1": ["all", "to/coordinator", "to/agent-2"],
    "viewer": [],
}
FORBIDDEN_PUTS = {
    "coordinator": [key("agent-1", "all"), key("agent-1", "to/coordinator"), key("viewer", "all"),
                    key("hub", "all"), key("coordinator", "to/coordinator"), key("coordinator", "traj"),
                    key("coordinator", "start"), key("coordinator", "history"), key("coordinator", "alive"),
                    key("coordinator", "to/viewer"), key("coordinator", "all/more"), key("coordinator", "x")],
    "agent-1": [key("agent-2", "all"), key("agent-2", "to/coordinator"), key("agent-2", "to/agent-3"),
                key("coordinator", "all"), key("coordinator", "to/agent-2"), key("coordinator", "events"),
                key("viewer", "all"), key("hub", "all"),
                key("agent-1", "events"), key("agent-1", "start"), key("agent-1", "history"), key("agent-1", "traj"),
                key("agent-1", "alive"), key("agent-1", "to/agent-1"), key("agent-1", "to/viewer"),
                key("agent-1", "all/more"), key("agent-1", "x")],
    "viewer": [key("viewer", "all"), key("viewer", "to/coordinator"), key("viewer", "events"),
               key("viewer", "traj"), key("coordinator", "all"), key("coordinator", "events"),
               key("agent-1", "all"), key("agent-1", "to/coordinator")],
}
#: Per identity: the queryables it serves (their answers must come back) and the ones it may not
#: declare (no answer may come back); liveliness tokens alike.
SERVES = {"coordinator": ["start", "history"], "agent-1": ["traj"], "viewer": []}
FORBIDDEN_SERVES = {
    "coordinator": [key("coordinator", "traj"), key("coordinator", "all"), key("agent-2", "traj")],
    "agent-1": [key("agent-1", "start"), key("agent-1", "all"), key("agent-2", "traj"), key("coordinator", "start")],
    "viewer": [key("viewer", "traj"), key("coordinator", "history"), key("agent-3", "traj")],
}
TOKENS = {"coordinator": ["alive"], "agent-1": ["alive"], "viewer": []}
FORBIDDEN_TOKENS = {
    "coordinator": [key("coordinator", "all"), key("agent-2", "alive")],
    "agent-1": [key("agent-1", "traj"), key("agent-2", "alive"), key("coordinator", "alive")],
    "viewer": [key("viewer", "alive")],
}


def test_each_role_writes_exactly_its_keys_through_the_hub(hub):
    listener = Listener(hub("coordinator"), [f"karma/{W}/**"])
    presence = []
    listener.session.liveliness().declare_subscriber(f"karma/{W}/**", lambda s: presence.append(str(s.key_expr)),
                                                     history=True)
    writers = {name: hub(name) for name in PUTS}
    time.sleep(0.5)  # the writers' links are up
    held = []
    for name, s in writers.items():
        # the forbidden first: from one session through one hub, they would arrive before the allowed
        for k in FORBIDDEN_PUTS[name]:
            s.put(k, f"{name} on {k}".encode())
        s.delete(key(name, "all"))  # nobody deletes anything
        for k in FORBIDDEN_SERVES[name] + [key(name, c) for c in SERVES[name]]:
            held.append(s.declare_queryable(k, lambda q, k=k, name=name: q.reply(k, f"{name} serves {k}".encode())))
        for k in FORBIDDEN_TOKENS[name] + [key(name, c) for c in TOKENS[name]]:
            held.append(s.liveliness().declare_token(k))
    allowed = {f"{name} on {key(name, c)}".encode() for name, cs in PUTS.items() for c in cs}
    for name, s in writers.items():
        for c in PUTS[name]:
            s.put(key(name, c), f"{name} on {key(name, c)}".encode())
    assert listener.wait_for(allowed) == allowed, "what each role writes reaches the coordinator"
    time.sleep(0.5)
    forbidden = {f"{name} on {k}".encode() for name, ks in FORBIDDEN_PUTS.items() for k in ks}
    arrived = [(k, data) for k, data, _ in listener.got]
    assert [a for a in arrived if a[1] in forbidden] == [], "the hub let a write of a key its writer never writes"
    assert [k for k, _, kind in listener.got if "DELETE" in kind] == []
    assert all(data in allowed for _, data in arrived)

    answers = {}
    for name in SERVES:
        for k in FORBIDDEN_SERVES[name] + [key(name, c) for c in SERVES[name]]:
            answers.setdefault(k, set())
    for k in answers:
        for reply in listener.session.get(k, timeout=2.0, consolidation=EVERY):
            if reply.ok is not None:
                answers[k].add(reply.ok.payload.to_bytes().decode())
    for name in SERVES:
        for c in SERVES[name]:
            assert answers[key(name, c)] == {f"{name} serves {key(name, c)}"}, "a query reaches the queryable"
        for k in FORBIDDEN_SERVES[name]:
            assert f"{name} serves {k}" not in answers[k], f"{name} answered a query on {k}"

    deadline = time.monotonic() + 5
    mine = {key(name, c) for name, cs in TOKENS.items() for c in cs}
    while not mine <= set(presence) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert mine <= set(presence)
    assert set(presence) - mine == set(), "a liveliness token on a key its holder may not hold"
    for h in held:
        h.undeclare()


def one_of_each(sender: int, to: int) -> list[m.Message]:
    """A well-formed message of every kind in ``sender``'s name (``to``: the one it addresses)."""
    other = 3 if to != 3 else 1
    hdr = dict(tick=1, sender=sender, run="r")
    return [
        m.Start(config=CFG.to_dict(), poses=[m.AgentPose(a, a, 0, 0) for a in range(1, 4)], **{**hdr, "tick": 0}),
        m.Tick(**hdr), m.State(x=1, y=1, heading=0, status=0, task=None, remaining=0, balance=20.0, version=1, **hdr),
        m.Trajectory(agent=sender, version=1, t0=1, x=1, y=1, heading=0, actions=[0], **hdr),
        m.Release(agent=to, task=1, **hdr),
        m.Assign(agent=to, task=1, pickup_x=1, pickup_y=1, delivery_x=2, delivery_y=2, **hdr),
        m.AssignAck(task=1, status=1, min_pickup=1, picked=False, min_task=2, **hdr),
        m.Turn(agent=to, index=0, **hdr),
        m.PlanDone(agent=sender, route_len=0, versions=[], negotiations=[], restores=[], cases={}, **hdr),
        m.Offer(to=to, round=1, actions=[0], delta_i=1, balance=20.0, versions=[], **hdr),
        m.Bid(to=to, round=1, delta_j=1, has_alternative=False, alternative=[], idle=False, balance=20.0, **hdr),
        m.Decision(to=to, round=1, other_yields=False, coin=None, version=1, payment=0.0, **hdr),
        m.Restore(to=to, version=1, actions=[0], **hdr),
        m.Levy(yielder=other, delta=1, round=1, **hdr),
        m.Gone(agent=other, cells=[(4, 4)], **hdr), m.Freeze(**hdr), m.End(**hdr),
        m.Report(astar_calls=1, balance=20.0, **hdr), m.Finished(**hdr),
    ]


def test_each_kind_a_role_never_sends_on_a_key_is_refused_for_its_kind_through_the_hub(hub):
    """Agent 1 and the coordinator publish (and serve) every kind on each key they write; the
    coordinator's and agent 2's gates admit exactly the kinds of each key and refuse the rest
    for their kind."""
    assert len(one_of_each(1, 2)) == len(m.AnyMessage.__args__)
    coord = Listener(hub("coordinator"), [key("agent-1", "all"), key("agent-1", "to/coordinator")])
    two = Listener(hub("agent-2"), [key("coordinator", "all"), f"karma/{W}/*/to/agent-2"])
    writers = {keys.COORDINATOR: hub("coordinator"), 1: hub("agent-1")}
    time.sleep(0.5)
    # on each key its writer publishes, every kind (numbered apart, so that none is a repeat)
    sent: dict[str, list[m.Message]] = {}
    seq = 0
    for (role, channel), _kinds in SENDS.items():
        sender = keys.COORDINATOR if role == "coordinator" else 1
        to = keys.COORDINATOR if channel == "to/coordinator" else 2
        k = {"to/coordinator": keys.outbox(W, sender, keys.COORDINATOR), "to/agent": keys.outbox(W, sender, 2),
             "all": keys.outbox(W, sender, keys.ALL)}.get(channel, key(keys.identity(sender), channel))
        msgs = []
        for msg in one_of_each(sender, to):
            seq += 1
            msgs.append(msgspec.structs.replace(msg, seq=seq))
        sent[k] = msgs
    held = []
    for k, msgs in sent.items():
        s = writers[keys.sender_of(W, k)]
        if k.endswith("/traj") or k.endswith("/start"):  # a queryable that answers with every kind
            held.append(s.declare_queryable(k, lambda q, k=k, msgs=msgs: [q.reply(k, encode(x)) for x in msgs]))
        else:
            for msg in msgs:
                s.put(k, encode(msg))
    on = lambda *ks: {encode(x) for k in ks for x in sent[k]}  # noqa: E731
    at_coordinator = on(key("agent-1", "all"), key("agent-1", "to/coordinator"))
    at_two = on(key("coordinator", "all"), key("coordinator", "to/agent-2"), key("agent-1", "to/agent-2"))
    wanted = at_coordinator | at_two
    arrived = coord.wait_for(at_coordinator) | two.wait_for(at_two)
    assert arrived == wanted, "the hub lets every message on a key its writer writes through"
    time.sleep(0.3)
    answers = {k: [r.ok.payload.to_bytes() for r in coord.session.get(k, timeout=2.0, consolidation=EVERY)
                   if r.ok is not None] for k in sent if k.endswith("/traj")}
    answers |= {k: [r.ok.payload.to_bytes() for r in two.session.get(k, timeout=2.0, consolidation=EVERY)
                    if r.ok is not None] for k in sent if k.endswith("/start")}
    for q in held:
        q.undeclare()

    def gate(me: int) -> Gate:
        g = Gate(W, me, Counters(), Refusals(keys.identity(me)))
        g.dims = Dims.of(CFG)
        return g

    gates = {keys.COORDINATOR: gate(keys.COORDINATOR), 2: gate(2)}
    by_key: dict[str, list[bytes]] = {}
    for lst, me in ((coord.got, keys.COORDINATOR), (two.got, 2)):
        for k, data, _ in lst:
            by_key.setdefault(k, []).append((me, data))
    for k, datas in answers.items():
        by_key[k] = [(keys.COORDINATOR if k.endswith("/traj") else 2, d) for d in datas]
    tried = 0
    for k, msgs in sent.items():
        role, channel = ("coordinator" if keys.sender_of(W, k) == keys.COORDINATOR else "agent",
                         keys.channel_of(W, k))
        got = by_key.get(k, [])
        assert len(got) == len(msgs), (k, len(got))
        for me, data in got:
            g = gates[me]
            msg = msgs[[encode(x) for x in msgs].index(data)]
            kind = type(msg)
            before = g.refusals.counts.copy()
            admitted = g.admit(k, data, "r")
            if kind in SENDS[(role, channel)]:
                assert admitted == msg, (k, kind.__name__, g.refusals.counts - before)
            else:
                tried += 1
                assert admitted is None
                assert g.refusals.counts - before == {f"{kind.__name__} from {msg.sender}: kind": 1}, (k, kind)
    assert tried == sum(len(m.AnyMessage.__args__) - len(kinds) for kinds in SENDS.values())
