"""``karma-demo``: a whole world on this machine — hub, coordinator and N agent processes.

It only starts commands (karma-hub, karma-coordinator, karma-agent) and watches them; it
imports no brain. Every process it started is ended by its PID when the run ends, on Ctrl-C,
or on an error, so nothing is left behind.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

from karma_dmapf.cli.files import check_writable
from karma_dmapf.cli.options import (
    OneLineParser,
    add_config_arguments,
    config_from_args,
    config_to_args,
    port,
    seconds,
    world,
)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Return once 127.0.0.1:port accepts connections (RuntimeError if it never does)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args[0]} exited with code {proc.returncode} before listening")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.02)
    raise RuntimeError(f"nothing listens on port {port} after {timeout:.0f} s")


def _listening(port: int, proc: subprocess.Popen) -> None:
    # Something listening on the port is not enough: it must be this process (which exits
    # with code 3 when its session cannot bind).
    try:
        wait_for_port(port, proc)
        proc.wait(timeout=0.3)
    except subprocess.TimeoutExpired:
        return  # still running: it is the one listening
    except RuntimeError:
        pass
    if proc.poll() == 3:
        raise PortTaken(f"port {port} is taken")
    if proc.poll() is not None:
        raise RuntimeError(f"{proc.args[0]} exited with code {proc.returncode} at start")


def command(name: str) -> list[str]:
    """The argv that starts an installed karma command (its entry point beside this Python, or
    the module when run from a source tree)."""
    here = os.path.join(os.path.dirname(sys.executable), name)
    if os.path.exists(here):
        return [here]
    module = {"karma-agent": "karma_dmapf.agent.cli", "karma-coordinator": "karma_dmapf.coordinator.cli"}.get(name)
    if module:
        return [sys.executable, "-m", module]
    return [sys.executable, "-c", "from karma_dmapf.coordinator.cli import hub_main; raise SystemExit(hub_main())"]


@dataclass
class World:
    """The processes of one local world."""

    procs: list[subprocess.Popen] = field(default_factory=list)

    def start(self, cmd: list[str], quiet: bool = True, log: str | None = None) -> subprocess.Popen:
        """Start one process of the world (its stderr to the file ``log``, if given)."""
        err = open(log, "wb") if log is not None else None  # noqa: SIM115 - the process holds it
        try:
            p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL if quiet else None, stderr=err)
        finally:
            if err is not None:
                err.close()  # (the child has its own copy)
        self.procs.append(p)
        return p

    def stop(self, grace: float = 3.0) -> None:
        """End every process still running: SIGTERM, then SIGKILL after ``grace`` seconds."""
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for p in self.procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


class PortTaken(RuntimeError):
    """The chosen port was taken by someone else before the world could listen on it."""


def run_world(config_args: list[str], agents: int, world: str = "demo", hub: bool = False,
              port: int | None = None, json_out: str | None = None, events_out: str | None = None,
              progress: bool = False, timeout: float = 600.0, extra_agent_args: list[str] | None = None,
              keystore: str | None = None) -> int:
    """Start a world, wait for the coordinator, stop everything; the coordinator's exit code.

    With no port given, a free one is chosen; if another process takes it first (a race no
    choice can exclude), the world is started again on another one. With a ``keystore`` the
    world is secured: mutual TLS, through a hub that enforces the world's access control.
    """
    if "--compiled-search" in (extra_agent_args or []):
        from karma_dmapf.engine.search import warm_kernels

        # compiled here once, so that the agents load the search kernels rather than each compile them
        warm_kernels()
    rc = 1
    for _ in range(3 if port is None else 1):
        try:
            rc = _run_world(config_args, agents, world, hub or keystore is not None, port or free_port(), json_out,
                            events_out, progress, timeout, extra_agent_args, keystore)
        except PortTaken as exc:
            sys.stderr.write(f"karma-demo: {exc}; trying another port\n")
            continue
        if rc != 3:  # 3: the coordinator could not open its session (its port was taken)
            return rc
        sys.stderr.write("karma-demo: the coordinator could not listen; trying another port\n")
    return rc


def _run_world(config_args, agents, world, hub, port, json_out, events_out, progress, timeout,
               extra_agent_args, keystore) -> int:
    endpoint = f"{'tls' if keystore else 'tcp'}/127.0.0.1:{port}"
    secure = ["--keystore", keystore] if keystore else []
    w = World()
    try:
        if hub:
            _listening(port, w.start(command("karma-hub") + ["--listen", endpoint, "--world", world] + secure))
            coord_net = ["--connect", endpoint]
            agent_net = ["--connect", endpoint, "--mode", "client"]
        else:
            coord_net = ["--listen", endpoint]
            agent_net = ["--connect", endpoint]
        cmd = (command("karma-coordinator") + config_args + ["--agents", str(agents), "--world", world] + coord_net
               + secure)
        if json_out:
            cmd += ["--json", json_out]
        if events_out:
            cmd += ["--events", events_out]
        if progress:
            cmd += ["--progress"]
        coord = w.start(cmd, quiet=False)
        if not hub:
            _listening(port, coord)
        for aid in range(1, agents + 1):
            w.start(command("karma-agent") + ["--id", str(aid), "--world", world, "--orphan-timeout", "5"]
                    + agent_net + secure + (extra_agent_args or []))
        return coord.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        sys.stderr.write(f"karma-demo: the run took longer than {timeout:.0f} s; stopping it\n")
        return 1
    except PortTaken:
        raise
    except RuntimeError as exc:
        sys.stderr.write(f"karma-demo: {exc}\n")
        return 1
    finally:
        w.stop()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-demo``."""
    p = OneLineParser(prog="karma-demo", description=__doc__.splitlines()[0])
    add_config_arguments(p)
    p.add_argument("--world", default="demo", type=world, help="world name: the key prefix karma/<world>/")
    p.add_argument("--hub", action="store_true", help="route through a karma-hub instead of a peer mesh")
    p.add_argument("--secure", action="store_true",
                   help="a secured world: a fresh keystore, mutual TLS, the hub enforcing the access control")
    p.add_argument("--port", type=port, help="TCP port on 127.0.0.1 (default: a free one)")
    p.add_argument("--json", metavar="FILE", help="write the run's metrics as JSON (as karma-sim does)")
    p.add_argument("--events", metavar="FILE", help="write the per-tick event record as JSON Lines")
    p.add_argument("--timeout", type=seconds, default=600.0, help="seconds the whole run may take")
    p.add_argument("--compiled-search", action="store_true",
                   help="the agents plan with the compiled search kernels (karma-agent --compiled-search)")
    args = p.parse_args(argv)
    try:
        cfg = config_from_args(args)
        for path, what in ((args.json, "the result"), (args.events, "the event record")):
            if path:
                check_writable(path, what)
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    keystore = None
    try:
        if args.secure:
            from karma_dmapf.security.keystore import create

            keystore = tempfile.mkdtemp(prefix="karma-keystore-")
            create(os.path.join(keystore, "keys"), args.world, cfg.agents)
        return run_world(config_to_args(cfg), cfg.agents, world=args.world, hub=args.hub, port=args.port,
                         json_out=args.json, events_out=args.events, progress=True, timeout=args.timeout,
                         extra_agent_args=["--compiled-search"] if args.compiled_search else None,
                         keystore=os.path.join(keystore, "keys") if keystore else None)
    except KeyboardInterrupt:
        sys.stderr.write("karma-demo: interrupted; every process was stopped\n")
        return 130
    finally:
        if keystore is not None:
            shutil.rmtree(keystore, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
