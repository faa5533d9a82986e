"""The central integration test: real processes over Zenoh equal the in-process simulator.

Every process runs on loopback (tcp/127.0.0.1, multicast scouting off) and is ended by PID.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import msgspec
import pytest

from karma_dmapf.cli.options import config_to_args
from karma_dmapf.coordinator.demo import command, free_port, run_world
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.run import simulate

#: every test here starts OS processes (python3 dev.py test -m "not processes" skips them)
pytestmark = pytest.mark.processes

POLICIES = ["token_passing", "egoistic", "utilitarian", "karma", "trip_karma"]


def _args(cfg: SimConfig) -> list[str]:
    return config_to_args(cfg)


def processes(cfg: SimConfig, tmp_path, world: str = "w", hub: bool = False, port: int | None = None,
              extra: list[str] | None = None, agent_args: list[str] | None = None):
    js, ev = tmp_path / f"{world}.json", tmp_path / f"{world}.jsonl"
    rc = run_world(_args(cfg) + (extra or []), cfg.agents, world=world, hub=hub, port=port, json_out=str(js),
                   events_out=str(ev), timeout=240, extra_agent_args=agent_args)
    assert rc == 0
    run = json.loads(js.read_text())["runs"][0]
    records = [json.loads(line)["record"] for line in ev.read_text().splitlines()]
    return run, records


def assert_same(run: dict, records: list[dict], cfg: SimConfig) -> None:
    sim = simulate(cfg)
    assert {k: run[k] for k in sim.metrics} == json.loads(json.dumps(sim.metrics))
    assert run["karma_balances"] == [float(b) for b in sim.karma_balances]
    assert run["negotiation_cases"] == sim.negotiation_cases
    enc = msgspec.json.Encoder()
    expected = [json.loads(enc.encode(r)) for r in sim.records]
    assert len(records) == len(expected) == cfg.ticks
    for got, want in zip(records, expected):
        assert got == want, f"event record of tick {want['tick']} differs"
    assert run["violations"] == 0
    assert run["faults"] == [] and run["departures"].get("interlocks", 0) == 0


@pytest.mark.parametrize("seed", [41, 42])
@pytest.mark.parametrize("policy", POLICIES)
def test_processes_over_zenoh_equal_the_simulator(policy, seed, tmp_path):
    cfg = SimConfig(policy=policy, grid=5, agents=10, ticks=100, seed=seed)
    run, records = processes(cfg, tmp_path, world=f"{policy}-{seed}", hub=(seed == 42))
    assert_same(run, records, cfg)
    negotiations = [n for r in records for n in r["negotiations"]]
    if policy != "token_passing":
        assert any(n[8] for n in negotiations), "no agent ever yielded"
    if policy in ("utilitarian", "karma", "trip_karma"):
        assert any(n[7] is not None for n in negotiations), "no coin was tossed"


def test_processes_equal_the_simulator_with_pay_to_society(tmp_path):
    # every Levy is a broadcast that changes balances: counted, like every order and outcome
    cfg = SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=42, payment="society")
    run, records = processes(cfg, tmp_path, world="society")
    assert_same(run, records, cfg)


def test_processes_equal_the_simulator_in_the_v1_step_order(tmp_path):
    cfg = SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=43, step_order="v1")
    run, records = processes(cfg, tmp_path, world="v1-order")
    assert_same(run, records, cfg)


@pytest.mark.heavy
@pytest.mark.parametrize("policy", POLICIES)
def test_processes_equal_the_simulator_on_10x10(policy, tmp_path):
    # for the benchmark run (pytest -m heavy): 30 agent processes
    cfg = SimConfig(policy=policy, grid=10, agents=30, ticks=100, seed=41)
    run, records = processes(cfg, tmp_path, world=f"big-{policy}", hub=True)
    assert_same(run, records, cfg)


@pytest.mark.heavy
def test_a_hundred_robots_on_kiva_through_a_hub_equal_the_simulator(tmp_path):
    # issue 25, point 8 (pytest -m heavy, about 2 minutes on 2 cores): karma-demo as a user runs it, with
    # the default timeouts; on a loaded machine a slow partner is waited for, never taken for dead
    js, ev = tmp_path / "kiva.json", tmp_path / "kiva.jsonl"
    proc = subprocess.run(command("karma-demo") + ["--map", "kiva", "--agents", "100", "--ticks", "50", "--hub",
                                                   "--json", str(js), "--events", str(ev)],
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = json.loads(js.read_text())["runs"][0]
    records = [json.loads(line)["record"] for line in ev.read_text().splitlines()]
    assert_same(run, records, SimConfig.from_dict(run["config"]))
    assert not any(run["departures"].values()), run["departures"]


def test_two_worlds_on_one_hub_never_see_each_other(tmp_path):
    port = free_port()
    a = SimConfig(policy="karma", grid=5, agents=6, ticks=40, seed=5)
    b = SimConfig(policy="utilitarian", grid=5, agents=8, ticks=40, seed=6)
    from karma_dmapf.coordinator.demo import World, command, wait_for_port
    hub = World()
    proc = hub.start(command("karma-hub") + ["--listen", f"tcp/127.0.0.1:{port}"])
    try:
        wait_for_port(port, proc)
        with ThreadPoolExecutor(2) as pool:
            fa = pool.submit(_world_via_hub, a, tmp_path, "alpha", port)
            fb = pool.submit(_world_via_hub, b, tmp_path, "beta", port)
            (ra, ea), (rb, eb) = fa.result(), fb.result()
    finally:
        hub.stop()
    assert_same(ra, ea, a)
    assert_same(rb, eb, b)


def _world_via_hub(cfg, tmp_path, world, port):
    from karma_dmapf.coordinator.demo import World, command
    w = World()
    js, ev = tmp_path / f"{world}.json", tmp_path / f"{world}.jsonl"
    net = ["--connect", f"tcp/127.0.0.1:{port}", "--world", world]
    try:
        coord = w.start(command("karma-coordinator") + _args(cfg) + ["--agents", str(cfg.agents), "--json", str(js),
                                                                   "--events", str(ev)] + net)
        for aid in range(1, cfg.agents + 1):
            w.start(command("karma-agent") + ["--id", str(aid), "--mode", "client"] + net)
        assert coord.wait(timeout=120) == 0
    finally:
        w.stop()
    return json.loads(js.read_text())["runs"][0], [json.loads(x)["record"] for x in ev.read_text().splitlines()]


def test_garbage_on_every_key_is_rejected_and_the_run_is_unchanged(tmp_path):
    import zenoh

    from karma_dmapf.cli.zenoh import zenoh_config
    from karma_dmapf.protocol import keys

    cfg = SimConfig(policy="karma", grid=5, agents=6, ticks=60, seed=9)
    port = free_port()
    stop = threading.Event()

    def inject():
        class A:  # the common zenoh flags; retry the connection often: the world starts later
            mode, multicast_scouting, no_gossip, lease_ms = "peer", False, False, None
            cfg = ['connect/retry:{"period_init_ms": 50, "period_max_ms": 200}']
            listen, connect = ["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{port}"]
        s = zenoh.open(zenoh_config(A()))
        try:
            targets = ([keys.outbox("junk", 0, -1), keys.outbox("junk", 3, 0)]
                       + [keys.outbox("junk", 0, i) for i in range(1, 7)])
            junk = [b"", b"\xff\x00garbage", msgspec.msgpack.encode({"type": "Tick", "tick": "x", "sender": 0}),
                    msgspec.msgpack.encode({"type": "State", "tick": 3, "sender": 2, "v": 1}),
                    msgspec.msgpack.encode({"type": "Tick", "tick": 1, "sender": 0, "v": 7})]
            while not stop.is_set():
                for k in targets:
                    for j in junk:
                        s.put(k, j)
                time.sleep(0.01)
        finally:
            s.close()

    t = threading.Thread(target=inject)
    t.start()
    try:
        # paced, so that the garbage surely meets the run (it connects once the world listens)
        run, records = processes(cfg, tmp_path, world="junk", port=port, extra=["--rate", "30"])
    finally:
        stop.set()
        t.join()
    assert_same(run, records, cfg)
    assert run["wire"]["rejected"] > 0  # the garbage did arrive, and was turned away
