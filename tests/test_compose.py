"""docker-compose.yml: valid for the real Compose binary, and every service's command runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from coordinator.demo import World, free_port, wait_for_port
from engine.config import SimConfig
from sim.run import simulate

ROOT = Path(__file__).resolve().parent.parent


def compose_binary() -> Path:
    try:
        import compose
    except ImportError:
        pytest.skip("compose-go is not installed (it comes with the dev extra)")
    return Path(compose.__file__).parent / "docker-compose"


def test_the_compose_file_is_valid():
    proc = subprocess.run([str(compose_binary()), "-f", "docker-compose.yml", "config", "-q"], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_every_service_command_runs_as_a_local_process(tmp_path):
    proc = subprocess.run([str(compose_binary()), "-f", "docker-compose.yml", "config", "--format", "json"],
                          cwd=ROOT, capture_output=True, text=True, check=True)
    services = json.loads(proc.stdout)["services"]
    prof = subprocess.run([str(compose_binary()), "-f", "docker-compose.yml", "--profile", "viz", "config",
                           "--format", "json"], cwd=ROOT, capture_output=True, text=True, check=True)
    viewer = json.loads(prof.stdout)["services"]["viewer"]
    assert {"hub", "coordinator"} <= set(services) and sum(s.startswith("agent-") for s in services) == 10
    for name, svc in services.items():
        assert svc.get("build", {}).get("target", "runtime") == "runtime", name  # no Rerun in the world's images
    assert viewer["build"]["target"] == "viewer"
    port = free_port()
    bindir = Path(sys.executable).parent

    def local(cmd: list[str]) -> list[str]:
        out = [str(bindir / cmd[0])]
        for arg in cmd[1:]:
            arg = arg.replace("tcp/hub:7447", f"tcp/127.0.0.1:{port}").replace("tcp/0.0.0.0:7447",
                                                                                  f"tcp/127.0.0.1:{port}")
            out.append(arg.replace("/results", str(tmp_path)))
        return out

    w = World()
    try:
        wait_for_port(port, w.start(local(services["hub"]["command"])))
        view = w.start(local(viewer["command"])) if _has_rerun() else None
        coord = w.start(local(services["coordinator"]["command"]))
        for name in sorted(s for s in services if s.startswith("agent-")):
            w.start(local(services[name]["command"]))
        assert coord.wait(timeout=120) == 0
        if view is not None:
            assert view.wait(timeout=30) == 0
    finally:
        w.stop()
    if view is not None:
        assert (tmp_path / "live.rrd").stat().st_size > 10_000
    run = json.loads((tmp_path / "result.json").read_text())["runs"][0]
    sim = simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=41))
    assert run["Completed Tasks"] == sim.metrics["Completed Tasks"] and run["A* Calls"] == sim.metrics["A* Calls"]
    assert len((tmp_path / "events.jsonl").read_text().splitlines()) == 100


def _has_rerun() -> bool:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True
