"""A link cut between two network namespaces this test creates: the cut-off agent holds still,
everyone else treats it as an obstacle, and nothing collides.

Needs root and iproute2; the namespaces, the veth pair and the private test addresses exist
only for the test and are deleted afterwards.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest

from karma_dmapf.cli.options import config_to_args
from karma_dmapf.coordinator.demo import World, command
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.security.keystore import create

pytestmark = [pytest.mark.processes,
              pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                                 reason="needs root and iproute2 for network namespaces")]


def sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True)


@pytest.fixture
def namespaces():
    tag = uuid.uuid4().hex[:6]
    a, b = f"kdm-a-{tag}", f"kdm-b-{tag}"
    va, vb = f"kva{tag}", f"kvb{tag}"
    try:
        sh("ip", "netns", "add", a)
        sh("ip", "netns", "add", b)
        sh("ip", "link", "add", va, "type", "veth", "peer", "name", vb)
        sh("ip", "link", "set", va, "netns", a)
        sh("ip", "link", "set", vb, "netns", b)
        sh("ip", "-n", a, "addr", "add", "10.213.7.1/30", "dev", va)
        sh("ip", "-n", b, "addr", "add", "10.213.7.2/30", "dev", vb)
        for ns, dev in ((a, va), (b, vb)):
            sh("ip", "-n", ns, "link", "set", "lo", "up")
            sh("ip", "-n", ns, "link", "set", dev, "up")
    except subprocess.CalledProcessError as exc:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.decode().strip()}")
    yield a, b, vb
    for ns in (a, b):
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _wait_listening(ns: str, host: str, port: int, timeout: float = 20.0) -> None:
    # the hub listens inside its namespace: probe it from there
    probe = f"import socket; socket.create_connection(({host!r}, {port}), timeout=0.5).close()"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", probe], capture_output=True)
        if done.returncode == 0:
            return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on {host}:{port} in {ns}")


def _last_tick(events) -> int:
    """The tick of the last complete line of a growing event record."""
    text = events.read_text()
    complete = text[:text.rfind("\n") + 1].splitlines()
    return json.loads(complete[-1])["record"]["tick"]


def test_a_cut_link_stops_one_agent_and_nothing_collides(namespaces, tmp_path):
    ns_a, ns_b, dev_b = namespaces
    cfg = SimConfig(policy="karma", grid=5, agents=8, ticks=120, seed=21)
    # a secured world (the hub listens beyond loopback): its keystore is made here, for this test
    keystore = tmp_path / "keys"
    create(keystore, "cut", cfg.agents, hosts=("10.213.7.1",))
    hub = "tls/10.213.7.1:7447"
    lease = ["--lease-ms", "1000", "--keystore", str(keystore)]
    js, ev = tmp_path / "run.json", tmp_path / "run.jsonl"
    args = config_to_args(cfg)
    w = World()
    victim = 8
    try:
        w.start(["ip", "netns", "exec", ns_a] + command("karma-hub") + ["--listen", hub, "--world", "cut"] + lease)
        _wait_listening(ns_a, "10.213.7.1", 7447)
        net = ["--world", "cut", "--mode", "client", "--connect", hub] + lease
        coord = w.start(["ip", "netns", "exec", ns_a] + command("karma-coordinator") + args +
                        ["--agents", str(cfg.agents), "--rate", "40", "--json", str(js), "--events", str(ev)] + net)
        for aid in range(1, cfg.agents + 1):
            ns = ns_b if aid == victim else ns_a
            w.start(["ip", "netns", "exec", ns] + command("karma-agent") +
                    ["--id", str(aid), "--orphan-timeout", "3"] + net)
        cut_at = None
        deadline = time.monotonic() + 90
        while cut_at is None and time.monotonic() < deadline:
            lines = ev.read_text().splitlines() if ev.exists() else []
            if len(lines) >= 30:
                sh("ip", "-n", ns_b, "link", "set", dev_b, "down")
                # the tick by which the link is surely down (on a loaded machine ``ip`` can take
                # longer than several ticks)
                cut_at = _last_tick(ev)
            time.sleep(0.01)
        assert cut_at is not None, "the run did not get going"
        assert coord.wait(timeout=180) == 0
    finally:
        w.stop()
    run = json.loads(js.read_text())["runs"][0]
    records = [json.loads(line)["record"] for line in ev.read_text().splitlines()]
    assert run["violations"] == 0
    assert len(records) == cfg.ticks
    after = [r for r in records if r["tick"] > cut_at + 10]
    assert after and all(a[0] != victim for r in after for a in r["agents"])
    assert any(e[0] == "delivered" for r in after for e in r["tasks"])
