"""Impostors on loopback: each of the 19 message types forged by an extra Zenoh session.

Against a secured world (mutual TLS, the hub enforcing the access control) nothing the impostor
sends reaches anyone, and one without a certificate cannot even connect. Against an open world
the impostor reads the run id and the state of the world from the broadcasts and sends messages
that its keys, senders and numbers make look real; then the semantic checks hold: no collision,
no Karma created, and the run ends either with the simulator's result or with what happened
recorded (a fault, a stopped agent). The attacks that only mutual TLS stops are named below.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
import zenoh

from karma_dmapf.cli.options import config_to_args
from karma_dmapf.coordinator.demo import World, command, free_port, run_world, wait_for_port
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.types import Action
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.codec import decode, decode_record, encode
from karma_dmapf.security.keystore import create
from karma_dmapf.sim.run import simulate

CFG = SimConfig(policy="karma", grid=5, agents=6, ticks=50, seed=9)
ATTACK_AT = 15  # the tick from which the impostor strikes

#: Forged by someone who can write under any identity's keys, these can change the run (safely,
#: and the result says how: a fault of the agent whose name was taken, a stopped agent, a stall,
#: an interlock): only mutual TLS and the hub's access control keep them out. The others the
#: checks refuse whenever they come, and the run is the simulator's.
MTLS_ONLY = {"Tick", "State", "Trajectory", "Assign", "Turn", "PlanDone", "Offer", "Bid", "Restore", "Levy",
             "Gone", "Freeze", "End", "Finished"}


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


class Impostor:
    """A Zenoh session of its own that watches the world and forges one kind of message."""

    def __init__(self, world: str, endpoint: str, kind: str, conf: zenoh.Config | None = None) -> None:
        self.world, self.kind = world, kind
        if conf is None:
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
            conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
            conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 200}')
            conf.insert_json5("connect/exit_on_failure", "false")
        self.session = zenoh.open(conf)
        self.run, self.tick, self.record, self.start = None, 0, None, None
        self.sent = 0
        self.session.declare_subscriber(keys.broadcasts(world), self._heard)
        self.session.declare_subscriber(keys.events(world), self._record)

    def _heard(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except Exception:
            return
        if msg.sender == m.COORDINATOR:
            self.run = msg.run
            self.tick = max(self.tick, msg.tick)
            if type(msg) is m.Start:
                self.start = msg

    def _record(self, sample) -> None:
        try:
            self.record = decode_record(sample.payload.to_bytes())
        except Exception:
            pass

    def put(self, sender: int, dest: int, msg: m.Message) -> None:
        self.session.put(keys.outbox(self.world, sender, dest), encode(msg))
        self.sent += 1

    def strike(self) -> None:
        """Forge its kind of message, a few times, as plausible as what it has seen makes it."""
        rec, run, t = self.record, self.run, self.tick
        if not rec.agents:  # everybody is gone: nobody left to speak for
            return
        busy = [a for a in rec.agents if a.task is not None] or rec.agents
        idle = [a for a in rec.agents if a.task is None] or rec.agents
        a, b = busy[0], idle[-1] if idle[-1].agent != busy[0].agent else rec.agents[-1]
        seq = 10**8 + self.sent
        hdr = dict(run=run, tick=t, seq=seq)
        forged = {
            "Start": lambda: (0, -1, m.Start(sender=0, config=CFG.to_dict(), poses=self.start.poses, **hdr)),
            "Tick": lambda: (0, -1, m.Tick(sender=0, **{**hdr, "tick": t + 1})),
            "State": lambda: (a.agent, 0, m.State(sender=a.agent, x=a.x, y=a.y, heading=a.heading, status=a.status,
                                                  task=a.task, remaining=0, balance=1e6, version=a.version, **hdr)),
            "Trajectory": lambda: (a.agent, -1, m.Trajectory(sender=a.agent, agent=a.agent, version=a.version + 1,
                                                             t0=t, x=a.x, y=a.y, heading=a.heading,
                                                             actions=[int(Action.FORWARD)] * 3, **hdr)),
            "Release": lambda: (0, a.agent, m.Release(sender=0, agent=a.agent, task=a.task or 1, **hdr)),
            "Assign": lambda: (0, b.agent, m.Assign(sender=0, agent=b.agent, task=9999, pickup_x=1, pickup_y=1,
                                                    delivery_x=3, delivery_y=3, **hdr)),
            "AssignAck": lambda: (a.agent, 0, m.AssignAck(sender=a.agent, task=9999, status=1, min_pickup=1,
                                                          picked=False, min_task=0, **hdr)),
            "Turn": lambda: (0, b.agent, m.Turn(sender=0, agent=b.agent, index=0, **hdr)),
            "PlanDone": lambda: (a.agent, 0, m.PlanDone(sender=a.agent, agent=a.agent, route_len=0, versions=[],
                                                        negotiations=[], restores=[], cases={}, **hdr)),
            "Offer": lambda: (a.agent, b.agent, m.Offer(sender=a.agent, to=b.agent, round=1, actions=[3, 3],
                                                        delta_i=5, balance=20.0, versions=[], **hdr)),
            "Bid": lambda: (b.agent, a.agent, m.Bid(sender=b.agent, to=a.agent, round=1, delta_j=0,
                                                    has_alternative=True, alternative=[0], idle=False,
                                                    balance=20.0, **hdr)),
            "Decision": lambda: (a.agent, b.agent, m.Decision(sender=a.agent, to=b.agent, round=1, other_yields=False,
                                                              coin=None, version=0, payment=-1000.0, **hdr)),
            "Restore": lambda: (a.agent, b.agent, m.Restore(sender=a.agent, to=b.agent, version=b.version + 1,
                                                            actions=[3, 3, 3], **hdr)),
            "Levy": lambda: (a.agent, -1, m.Levy(sender=a.agent, yielder=a.agent, delta=30, round=1, **hdr)),
            "Gone": lambda: (0, -1, m.Gone(sender=0, agent=b.agent, cells=[(b.x, b.y)], **hdr)),
            "Freeze": lambda: (0, -1, m.Freeze(sender=0, **hdr)),
            "End": lambda: (0, -1, m.End(sender=0, **hdr)),
            "Report": lambda: (a.agent, 0, m.Report(sender=a.agent, astar_calls=10**6, balance=1e6, **hdr)),
            "Finished": lambda: (0, -1, m.Finished(sender=0, **hdr)),
            "Nothing": lambda: (None, None, None),
        }[self.kind]
        sender, dest, msg = forged()
        if msg is None:
            self.sent += 1
            return
        self.put(sender, dest, msg)

    def loop(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if self.record is not None and self.run is not None and self.tick >= ATTACK_AT and self.sent < 3:
                self.strike()
            time.sleep(0.02)

    def close(self) -> None:
        self.session.close()


def attacked_run(kind: str, tmp_path, secured: bool = False):
    """A world of processes with an impostor forging ``kind``: (result row, impostor's sends)."""
    port = free_port()
    js = tmp_path / f"{kind}.json"
    stop = threading.Event()
    holder = {}

    def impostor():
        endpoint = f"tcp/127.0.0.1:{port}"
        holder["imp"] = imp = Impostor(f"atk-{kind}", endpoint, kind)
        try:
            imp.loop(stop)
        except Exception as exc:  # the impostor itself must not fail silently: it would attack less
            holder["error"] = exc
        finally:
            imp.close()

    t = threading.Thread(target=impostor)
    t.start()
    try:
        # (a forgery that stalls an open world is waited out within the run's time, not for the
        # default minutes a slow machine is given: the test is of the harm, not of patience)
        rc = run_world(config_to_args(CFG) + ["--rate", "40", "--turn-timeout", "8"], CFG.agents,
                       world=f"atk-{kind}", port=port, json_out=str(js), timeout=120,
                       extra_agent_args=["--bid-timeout", "2"])
    finally:
        stop.set()
        t.join()
    assert rc == 0, f"the coordinator failed under a forged {kind}"
    assert "error" not in holder, f"the impostor forging {kind} failed: {holder.get('error')!r}"
    return json.loads(js.read_text())["runs"][0], holder["imp"].sent


KINDS = ["Start", "Tick", "State", "Trajectory", "Release", "Assign", "AssignAck", "Turn", "PlanDone", "Offer", "Bid",
         "Decision", "Restore", "Levy", "Gone", "Freeze", "End", "Report", "Finished"]


@pytest.mark.processes
def test_an_open_world_holds_against_every_forged_message_type(tmp_path):
    sim = simulate(CFG)
    with ThreadPoolExecutor(3) as pool:
        runs = dict(zip(KINDS, pool.map(lambda k: attacked_run(k, tmp_path), KINDS)))
    for kind, (run, sent) in runs.items():
        assert sent > 0, f"the impostor never struck with {kind}"
        assert run["violations"] == 0, f"a forged {kind} made robots collide"
        assert sum(run["karma_balances"]) == pytest.approx(20 * CFG.agents), f"a forged {kind} created Karma"
        assert max(run["karma_balances"]) < 1e5
        same = all(run[k] == v or (v != v and run[k] != run[k]) for k, v in sim.metrics.items())
        if kind not in MTLS_ONLY:
            assert same, f"a forged {kind} changed the result"
        assert same or run["departed"], f"a forged {kind} changed the result and the result does not say so"
        assert run["departed"] or same


def secured_world(tmp_path, world: str):
    store = create(tmp_path / "keys", world, CFG.agents)
    return store, free_port()


@pytest.mark.processes
def test_a_secured_world_delivers_nothing_an_impostor_forges(tmp_path):
    store, port = secured_world(tmp_path, "fort")
    endpoint = f"tls/127.0.0.1:{port}"
    # an outsider without a certificate of the world's CA: refused at the handshake
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(store.ca)}))
    w = World()
    js = tmp_path / "run.json"
    stop = threading.Event()
    try:
        wait_for_port(port, w.start(command("karma-hub") + ["--listen", endpoint, "--world", "fort",
                                                            "--keystore", str(store.root)]))
        with pytest.raises(Exception, match="Unable to connect"):
            zenoh.open(c)
        # an insider with the viewer's certificate (it may only read) forges every kind on every key
        cert, key = store.enclave("viewer")
        v = zenoh.Config()
        v.insert_json5("mode", '"client"')
        v.insert_json5("connect/endpoints", json.dumps([endpoint]))
        v.insert_json5("scouting/multicast/enabled", "false")
        v.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(store.ca), "enable_mtls": True,
                                                         "connect_private_key": str(key),
                                                         "connect_certificate": str(cert)}))
        imps = [Impostor("fort", endpoint, kind, conf=v) for kind in KINDS]
        threads = [threading.Thread(target=imp.loop, args=(stop,)) for imp in imps]
        for th in threads:
            th.start()
        coord = w.start(command("karma-coordinator") + config_to_args(CFG) +
                        ["--agents", str(CFG.agents), "--world", "fort", "--mode", "client", "--connect", endpoint,
                         "--keystore", str(store.root), "--json", str(js), "--rate", "40"])
        for aid in range(1, CFG.agents + 1):
            w.start(command("karma-agent") + ["--id", str(aid), "--world", "fort", "--mode", "client",
                                              "--connect", endpoint, "--keystore", str(store.root)])
        assert coord.wait(timeout=120) == 0
    finally:
        stop.set()
        w.stop()
    for th in threads:
        th.join()
    assert all(imp.sent > 0 for imp in imps), "the insider read the world's broadcasts and struck"
    run = json.loads(js.read_text())["runs"][0]
    sim = simulate(CFG)
    assert run["Completed Tasks"] == sim.metrics["Completed Tasks"] and run["A* Calls"] == sim.metrics["A* Calls"]
    assert run["karma_balances"] == sim.karma_balances
    assert run["departed"] is False and run["rejected"] == {}, "nothing forged got as far as a process"
    for imp in imps:
        imp.close()


@pytest.mark.processes
def test_a_second_process_with_a_live_id_is_refused(tmp_path):
    import subprocess

    port = free_port()
    w = World()
    try:
        coord = w.start(command("karma-coordinator") + config_to_args(CFG) +
                        ["--agents", str(CFG.agents), "--world", "twins", "--listen", f"tcp/127.0.0.1:{port}",
                         "--join-timeout", "30"])
        wait_for_port(port, coord)
        net = ["--world", "twins", "--connect", f"tcp/127.0.0.1:{port}"]
        w.start(command("karma-agent") + ["--id", "3"] + net)
        time.sleep(1.5)
        twin = subprocess.run(command("karma-agent") + ["--id", "3"] + net, capture_output=True, text=True,
                              timeout=30)
        assert twin.returncode == 2
        assert twin.stderr.strip().splitlines() == ["karma-agent: error: agent 3 is already alive in world "
                                                    "'twins'; each id may run once"]
        other = subprocess.run(command("karma-coordinator") + config_to_args(CFG) +
                               ["--agents", str(CFG.agents), "--world", "twins", "--connect",
                                f"tcp/127.0.0.1:{port}"], capture_output=True, text=True, timeout=30)
        assert other.returncode == 2 and "a coordinator is already alive in world 'twins'" in other.stderr
    finally:
        w.stop()
