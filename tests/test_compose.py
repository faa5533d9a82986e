"""docker-compose.yml and the Dockerfile, as far as a machine without a Docker engine allows: the
compose file is valid for the real Compose binary, and the image's own files, installed by the
image's own RUN step into a fresh virtual environment, run every service's command (the secured
world: keystore, hub, coordinator, agents) on loopback to the simulator's result."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

from karma_dmapf.coordinator.demo import World, free_port, wait_for_port
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.sim.run import simulate

ROOT = Path(__file__).resolve().parent.parent


def compose_binary() -> Path:
    try:
        import compose
    except ImportError:
        pytest.skip("compose-go is not installed (it comes with the dev extra)")
    return Path(compose.__file__).parent / "docker-compose"


def compose_config(*extra: str) -> dict:
    proc = subprocess.run([str(compose_binary()), "-f", "docker-compose.yml", *extra, "config", "--format", "json"],
                          cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout)["services"]


def test_the_compose_file_is_valid():
    proc = subprocess.run([str(compose_binary()), "-f", "docker-compose.yml", "config", "-q"], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_the_world_is_secured_by_default():
    services = compose_config()
    assert {"keys", "hub", "coordinator"} <= set(services) and sum(s.startswith("agent-") for s in services) == 10
    for name, svc in services.items():
        assert svc.get("build", {}).get("target", "runtime") == "runtime", name  # no Rerun in the world's images
        cmd = svc["command"]
        if name != "keys":
            assert "--keystore" in cmd and all(not a.startswith("tcp/") for a in cmd), name
    assert compose_config("--profile", "viz")["viewer"]["build"]["target"] == "viewer"


def test_each_service_holds_its_own_enclave_and_nothing_else_of_the_keystore():
    services = compose_config("--profile", "viz")
    for name, svc in services.items():
        mounts = [v for v in svc.get("volumes", []) if v.get("source") == "keys"]
        if name == "keys":
            continue
        identity = {"coordinator": "coordinator", "hub": "hub", "viewer": "viewer"}.get(name, name)
        # no one else's private key and not the CA's: a compromised robot cannot speak for another
        assert [(v["target"], v.get("read_only"), v.get("volume", {}).get("subpath")) for v in mounts] == \
            [("/keys", True, f"enclaves/{identity}")], name


def runtime_stage() -> tuple[list[tuple[list[str], str]], list[str]]:
    """The COPY lines (sources, destination) and RUN commands of the Dockerfile's first stage."""
    copies, runs, stage = [], [], 0
    for line in (ROOT / "Dockerfile").read_text().replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if not words:
            continue
        if words[0] == "FROM":
            stage += 1
            if stage > 1:
                break
        elif words[0] == "COPY":
            copies.append((words[1:-1], words[-1]))
        elif words[0] == "RUN":
            runs.extend(part.strip() for part in " ".join(words[1:]).split("&&"))
    return copies, runs


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> Path:
    """The image's /app as its COPY lines lay it out, installed by its RUN step into a fresh venv."""
    app = tmp_path_factory.mktemp("image") / "app"
    app.mkdir()
    copies, runs = runtime_stage()
    for sources, dest in copies:
        for src in sources:
            target = app / dest if not dest.endswith("/") else app / dest / Path(src).name
            if (ROOT / src).is_dir():
                shutil.copytree(ROOT / src, target, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ROOT / src, target)
    env_dir = app.parent / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    pips = [r for r in runs if r.startswith("pip ")]
    assert pips, "the Dockerfile installs the project with pip"
    for r in runs:  # the image's user and folders are the container's business, not this machine's
        assert r.startswith(("pip ", "useradd ", "mkdir ", "chown ", "cd /", "python -m karma_dmapf.engine.search")), r
    for r in pips:
        subprocess.run([str(env_dir / "bin" / "python"), "-m", *shlex.split(r)], cwd=app, check=True,
                       stdout=subprocess.DEVNULL)
    # the image compiles its search kernels into the cache its containers load (NUMBA_CACHE_DIR)
    assert "python -m karma_dmapf.engine.search" in runs
    assert "NUMBA_CACHE_DIR=/numba-cache" in (ROOT / "Dockerfile").read_text()
    cache = app.parent / "numba-cache"
    warm = subprocess.run([str(env_dir / "bin" / "python"), "-m", "karma_dmapf.engine.search"], cwd=app.parent,
                          check=True, capture_output=True, text=True, env={**os.environ, "NUMBA_CACHE_DIR": str(cache)})
    assert "compiled and cached" in warm.stdout and any(cache.rglob("*.nbi"))
    return env_dir / "bin"


@pytest.mark.processes
@pytest.mark.xdist_group("image")  # one worker builds the image once for both
def test_every_service_runs_from_the_image_install_secured(image, tmp_path, monkeypatch):
    # the image's ENV: its processes load the kernels its build compiled
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(image.parent.parent / "numba-cache"))
    services = compose_config()
    port = free_port()
    keys, results = tmp_path / "keys", tmp_path / "results"
    results.mkdir()

    def local(name: str) -> list[str]:
        """A service's command as a local process, its mounts mapped to folders here."""
        svc = services[name]
        mounts = {"/results": str(results)}
        for v in svc.get("volumes", []):
            if v.get("source") == "keys":
                mounts[v["target"]] = str(keys / v.get("volume", {}).get("subpath", ""))
        out = [str(image / svc["command"][0])]
        for arg in svc["command"][1:]:
            for a, b in (("tls/hub:7447", f"tls/127.0.0.1:{port}"), ("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")):
                arg = arg.replace(a, b)
            for target, here in mounts.items():
                if arg == target or arg.startswith(target + "/"):
                    arg = here + arg[len(target):]
            out.append(arg)
        return out

    subprocess.run(local("keys"), check=True, capture_output=True)
    assert subprocess.run(local("keys"), capture_output=True).returncode == 0  # kept
    w = World()
    try:
        wait_for_port(port, w.start(local("hub")))
        coord = w.start(local("coordinator"))
        for name in sorted(s for s in services if s.startswith("agent-")):
            w.start(local(name))
        assert coord.wait(timeout=120) == 0
    finally:
        w.stop()
    run = json.loads((results / "result.json").read_text())["runs"][0]
    sim = simulate(SimConfig(policy="karma", grid=5, agents=10, ticks=100, seed=41))
    assert run["Completed Tasks"] == sim.metrics["Completed Tasks"] and run["A* Calls"] == sim.metrics["A* Calls"]
    assert run["departed"] is False
    assert len((results / "events.jsonl").read_text().splitlines()) == 100
    # the image's install finds its data without the source tree beside it
    out = subprocess.run([str(image / "karma-experiments"), "list"], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0 and "efficiency" in out.stdout, out.stderr
    out = subprocess.run([str(image / "python"), "-c",
                          "from karma_dmapf.sim.reference import load; print(len(load()))"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.stdout.strip() == "55", out.stderr
    assert sys.prefix not in str(image)


@pytest.mark.processes
@pytest.mark.xdist_group("image")
def test_the_image_carries_the_built_in_maps(image, tmp_path):
    done = subprocess.run([str(image / "karma-sim"), "--map", "kiva", "--agents", "8", "--ticks", "5", "--seeds", "1",
                           "--policy", "karma", "--jobs", "1"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert "map kiva (46x33, 1278 free cells)" in done.stdout
