"""The fuzzer: mutated messages into brains taken from the middle of a run, through exactly the
admission a process applies (:class:`protocol.gate.Gate`), counting what comes out.

A world is run over the in-memory bus with one view per agent (as processes have) and the
coordinator auditing; at the chosen moment every brain is copied, and every message each
received so far (as the bytes and key it came on) is kept as a seed. Each fuzzed message is a
seed mutated (a field set to an extreme, a wrong type, a list grown or emptied, a tag changed,
bytes flipped or cut, another sender's key or another channel of its own; or its structure: deep
nesting, a huge container, a lying length header, a long key, an invented sender: :func:`structural`)
and handed to a fresh copy of the brain now and then; a crash is an exception out of the brain, a
hang a message that takes over a second.

:func:`live` fuzzes a running secured world of processes instead, over Zenoh, with the
certificates of its insiders (``benchmarks/fuzz.py --live``).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import msgspec
import numpy as np

import karma_dmapf.engine.search.compiled as compiled
from karma_dmapf.agent.brain import AgentBrain
from karma_dmapf.coordinator.brain import CoordinatorBrain, Phase
from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.reservations import TrajectoryView
from karma_dmapf.protocol import keys
from karma_dmapf.protocol import messages as m
from karma_dmapf.protocol.checks import Refusals, World
from karma_dmapf.protocol.codec import encode
from karma_dmapf.protocol.gate import Counters, Gate
from karma_dmapf.protocol.messages import ALL, COORDINATOR
from karma_dmapf.sim.bus import Bus

WORLD = "fuzz"
_KINDS = [t.__name__ for t in m.AnyMessage.__args__]


@dataclass
class Snapshot:
    """Brains in the middle of a run, and what each received so far."""

    config: SimConfig
    run: str
    coordinator: CoordinatorBrain
    agents: dict[int, AgentBrain]
    seeds: dict[int, list[tuple[str, bytes]]]  # per receiver: (key, bytes)


class _Recorder(Bus):
    def __init__(self, coordinator, agents, stop) -> None:
        super().__init__(coordinator, agents)
        self.stop = stop
        self.seeds: dict[int, list[tuple[str, bytes]]] = {a: [] for a in [COORDINATOR, *agents]}

    def before_delivery(self) -> None:
        if self.queue:
            sender, (dest, msg) = self.queue[0]
            data, key = encode(msg), keys.outbox(WORLD, sender, dest)
            for r in ([a for a in self.agents if a != sender] + ([COORDINATOR] if sender != COORDINATOR else [])
                      if dest == ALL else [dest] + ([COORDINATOR] if sender != COORDINATOR else [])):
                self.seeds[r].append((key, data))
        if self.stop(self.coordinator):
            self.queue.clear()


def snapshot(config: SimConfig, tick: int, phase: Phase = Phase.PLANNING, turns: int = 2) -> Snapshot:
    """The world at ``tick``: in the planning phase after ``turns`` turns began, or in another phase."""
    grid = grid_for(config)
    run = "fuzz-run"
    coord = CoordinatorBrain(config, run=run, audit=True)
    agents = {a: AgentBrain(a, config, view=TrajectoryView(grid, config.depth), run=run) for a in coord.ids}

    def stop(c: CoordinatorBrain) -> bool:
        return c.tick >= tick and c.phase is phase and (phase is not Phase.PLANNING or c.this_tick.turn >= turns)

    bus = _Recorder(coord, agents, stop)
    bus.run(coord.start())
    return Snapshot(config, run, coord, agents, bus.seeds)


# ---------------------------------------------------------------------- mutations
_INTS = (-1, 0, 1, 2, -2**31, 2**31, 2**63 - 1, -2**63, 10**6, 999_999_999)
_CHANNELS = ("all", "to/coordinator", "to/agent-1", "to/agent-2", "to/viewer", "traj", "start", "events", "history",
             "alive")
_FLOATS = (math.nan, math.inf, -math.inf, -1.0, 0.0, 1e300, -1e300, 20.0, 1e6)


def _pick(rng: np.random.Generator, options):
    return options[int(rng.integers(len(options)))]


def _mutate_value(v, rng: np.random.Generator):
    r = rng.random()
    if isinstance(v, bool):
        return not v if r < 0.7 else _pick(rng, [None, 0, "x"])
    if isinstance(v, int):
        if r < 0.5:
            return _pick(rng, _INTS)
        if r < 0.8:
            return v + int(rng.integers(-3, 4))
        return _pick(rng, [None, 1.5, "7", [v]])
    if isinstance(v, float):
        return _pick(rng, _FLOATS) if r < 0.8 else _pick(rng, [None, 3, "1.0"])
    if isinstance(v, str):
        return _pick(rng, ["", "x" * 300, "DROP", v + "\x00"]) if r < 0.8 else 5
    if isinstance(v, list):
        if not v or r < 0.2:
            return [int(x) for x in rng.integers(-5, 400, size=int(rng.integers(0, 200)))]
        if r < 0.4:
            return v * int(rng.integers(2, 50))
        if r < 0.6:
            return v[: int(rng.integers(len(v)))]
        i = int(rng.integers(len(v)))
        return v[:i] + [_mutate_value(v[i], rng)] + v[i + 1:]
    if isinstance(v, dict):
        if not v or r < 0.3:
            return {**v, "junk": [1, 2], str(rng.integers(99)): -1}
        k = list(v)[int(rng.integers(len(v)))]
        return {**v, k: _mutate_value(v[k], rng)}
    if v is None:
        return _pick(rng, [0, -1, 10**9, "x", [], 1.5])
    return v


def structural(key: str, data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """A message mutated in its structure rather than its values, the way a decoder is attacked:
    a field nested thousands of arrays deep, a container grown huge, a length header that lies,
    a key grown long or naming an invented sender."""
    what = int(rng.integers(5))
    obj = msgspec.msgpack.decode(data)
    fields = [f for f in obj if f != "type"]
    name = fields[int(rng.integers(len(fields)))] if fields else "type"
    hole = msgspec.msgpack.encode("\x00HOLE\x00")
    if what == 0:  # nesting: the value becomes an array `depth` deep (no encoder would build it)
        depth = int(_pick(rng, [100, 1_000, 100_000]))
        obj[name] = "\x00HOLE\x00"
        return key, msgspec.msgpack.encode(obj).replace(hole, b"\x91" * depth + b"\x01")
    if what == 1:  # a huge container: a long list or a wide table
        obj[name] = list(range(200_000)) if rng.random() < 0.5 else {f"k{i}": i for i in range(20_000)}
        return key, msgspec.msgpack.encode(obj)
    if what == 2:  # a length header that lies: an array32 of 2**32 - 1 elements, then a few bytes
        obj[name] = "\x00HOLE\x00"
        return key, msgspec.msgpack.encode(obj).replace(hole, b"\xdd\xff\xff\xff\xff\x01\x02")
    if what == 3:  # a long key
        return key + "/" + "x" * int(_pick(rng, [300, 10_000])), data
    parts = key.split("/")  # an invented sender: one of a million ids
    parts[2] = keys.identity(int(rng.integers(1_000, 1_000_000)))
    return "/".join(parts), data


def mutate(key: str, data: bytes, rng: np.random.Generator, now: int | None = None) -> tuple[str, bytes]:
    """A mutated copy of one message (its key, its bytes); most of them moved to the tick ``now``
    (or one beside it) so that they reach the brain's logic rather than its tick window."""
    r = rng.random()
    if r >= 0.95:
        return structural(key, data, rng)
    if r < 0.1:  # bytes flipped, cut or grown
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 6))):
            if b:
                b[int(rng.integers(len(b)))] = int(rng.integers(256))
        if rng.random() < 0.3:
            b = b[: int(rng.integers(len(b) + 1))]
        return key, bytes(b)
    if r < 0.125:  # someone else's key
        sender = _pick(rng, [0, 1, 2, 3, 999, -1])
        parts = key.split("/")
        parts[2] = keys.identity(int(sender)) if sender >= 0 else "nobody"
        return "/".join(parts), data
    if r < 0.15:  # another channel of the same writer: one it never sends this on, or none of its own
        parts = key.split("/")[:3]
        return "/".join(parts + [_pick(rng, _CHANNELS + (f"to/{parts[2]}",))]), data
    obj = msgspec.msgpack.decode(data)
    if now is not None and rng.random() < 0.7:
        obj["tick"] = now + int(rng.integers(-1, 2))
        if rng.random() < 0.3:  # only moved in time: a message of the right shape at the wrong moment
            return key, msgspec.msgpack.encode(obj)
    if r < 0.22:  # another kind's tag on these fields
        obj["type"] = _KINDS[int(rng.integers(len(_KINDS)))]
    else:
        for _ in range(int(rng.integers(1, 3))):
            field_name = list(obj)[int(rng.integers(len(obj)))]
            if field_name == "type" and rng.random() < 0.8:
                continue
            obj[field_name] = _mutate_value(obj[field_name], rng)
    try:
        return key, msgspec.msgpack.encode(obj)
    except (TypeError, OverflowError, msgspec.EncodeError):
        return key, data[:-1]


# ---------------------------------------------------------------------- the fuzzer
@dataclass
class Stats:
    """What came of the fuzzed messages."""

    fed: int = 0
    admitted: int = 0
    turned_away: int = 0  # by the gate: undecodable, wrong key, does not fit the run
    other_runs_repeats_echoes: int = 0
    refused_by_brain: int = 0
    crashes: list[str] = field(default_factory=list)
    hangs: list[str] = field(default_factory=list)
    slowest: float = 0.0

    def accounted(self) -> bool:
        """Whether every message fed is counted somewhere."""
        return self.fed == self.admitted + self.turned_away + self.other_runs_repeats_echoes


def fuzz(snap: Snapshot, receiver: int, n: int, seed: int = 0, refresh: int = 100,
         kinds: tuple[str, ...] | None = None) -> Stats:
    """Feed ``n`` mutated messages to one brain of the snapshot (COORDINATOR or an agent id)."""
    rng = np.random.default_rng(seed)
    seeds = [s for s in snap.seeds[receiver]
             if kinds is None or msgspec.msgpack.decode(s[1]).get("type") in kinds]
    if not seeds:
        raise ValueError(f"no message of {kinds} reached {receiver} before the snapshot")
    # Python searches throughout: a process that crossed the kernels' budget in an earlier run would
    # load and compile them inside one fuzzed message (13 s under a loaded test run, counted as a hang)
    saved = compiled._choice
    compiled.use_compiled(False)
    try:
        return _fuzz(snap, receiver, n, rng, seeds, refresh)
    finally:
        compiled.use_compiled(saved)


def _fuzz(snap: Snapshot, receiver: int, n: int, rng: np.random.Generator, seeds, refresh: int) -> Stats:
    stats = Stats()
    original = snap.coordinator if receiver == COORDINATOR else snap.agents[receiver]
    brain = gate = None
    for i in range(n):
        if i % refresh == 0:
            brain = copy.deepcopy(original)
            counters, refusals = Counters(), Refusals(f"fuzzed {receiver}")
            gate = Gate(WORLD, receiver, counters, refusals)
            gate.dims = World.of(snap.config)
        key, data = seeds[int(rng.integers(len(seeds)))]
        key, data = mutate(key, data, rng, brain.tick)
        stats.fed += 1
        before = (gate.counters.rejected, gate.counters.foreign + gate.counters.duplicates + gate.counters.echoes)
        t0 = time.perf_counter()
        try:
            msg = gate.admit(key, data, snap.run)
        except Exception as exc:  # what no process may see: the gate must contain it
            stats.crashes.append(f"gate: {type(exc).__name__}: {exc}"[:300])
            continue
        if msg is None:
            stats.turned_away += gate.counters.rejected - before[0]
            stats.other_runs_repeats_echoes += (gate.counters.foreign + gate.counters.duplicates
                                                + gate.counters.echoes) - before[1]
            continue
        stats.admitted += 1
        refused = brain.refusals.total() if receiver != COORDINATOR else sum(brain.rejected.values())
        try:
            brain.handle(msg)
        except Exception as exc:  # what the runtime would contain; the fuzzer counts it as a crash
            stats.crashes.append(f"{type(msg).__name__}: {type(exc).__name__}: {exc}"[:300])
            brain = copy.deepcopy(original)
        dt = time.perf_counter() - t0
        stats.slowest = max(stats.slowest, dt)
        if dt > 1.0:
            stats.hangs.append(f"{type(msg).__name__} took {dt:.1f} s")
        after = brain.refusals.total() if receiver != COORDINATOR else sum(brain.rejected.values())
        stats.refused_by_brain += after - refused
    return stats


# ---------------------------------------------------------------------- the live fuzzer
@dataclass
class Live:
    """What came of a live fuzz run: mutated messages published into a running secured world."""

    sent: dict[str, int] = field(default_factory=dict)  # per insider identity
    passed_hub: dict[str, int] = field(default_factory=dict)  # of those, what a reader of every key saw
    passed_keys: dict[str, dict[str, int]] = field(default_factory=dict)  # per insider: the keys they came on
    replies: int = 0  # mutated answers the insider agent's queryable gave
    seeds: int = 0  # real messages captured
    exit_codes: dict[str, int | None] = field(default_factory=dict)  # None: still running at the end
    stopped: list[str] = field(default_factory=list)  # still running when the harness ended them
    result_written: bool = False
    violations: int | None = None
    rejected: int | None = None  # what the coordinator's gate and brain turned away, from its result
    departed: bool | None = None
    faults: list[dict] = field(default_factory=list)  # the agents the coordinator found lying, from its result
    seconds: float = 0.0

    def deaths(self) -> list[str]:
        """The processes that ended by themselves with anything but success (the hub is never meant to end)."""
        return [name for name, code in self.exit_codes.items()
                if name not in self.stopped and (code != 0 or name == keys.HUB_NAME)]


def _insider(store, endpoint: str, world: str, name: str):
    """A Zenoh session of this process holding ``name``'s certificate (a client of the hub)."""
    import argparse

    import zenoh

    from karma_dmapf.cli.zenoh import zenoh_config

    args = argparse.Namespace(mode="client", multicast_scouting=False, no_gossip=False, listen=[], connect=[endpoint],
                              lease_ms=None, cfg=[], keystore=str(store.root), world=world, insecure=False)
    return zenoh.open(zenoh_config(args, identity=name))


def _rehome(key: str, data: bytes, name: str, pid: int | None, seq: int) -> tuple[str, bytes]:
    """A captured message moved under ``name``'s prefix and, for an identity that has an id, in its
    name: what an insider can say with its own certificate."""
    parts = key.split("/")
    parts[2] = name
    if pid is None:
        return "/".join(parts), data
    obj = msgspec.msgpack.decode(data)
    obj["sender"], obj["seq"] = pid, seq
    return "/".join(parts), msgspec.msgpack.encode(obj)


def live(config: SimConfig, messages: int, work, seed: int = 0, insider: int = 1, attack_at: int = 3,
         rate: float = 20.0, timeout: float = 180.0, world: str = "livefuzz") -> Live:
    """Run a secured world of processes (a keystore made in ``work``, a hub enforcing the access
    control, mutual TLS) and, from ``attack_at`` on, publish ``messages`` mutated copies of real
    messages into it through the hub: from a session holding agent ``insider``'s certificate (most
    moved under its prefix and into its name, so that they reach the gates and brains) and from
    one holding the viewer's (which the hub must drop). What each process's exit code was, and
    what the coordinator wrote, is the answer."""
    import hashlib
    import subprocess
    import threading
    from pathlib import Path

    from karma_dmapf.cli.options import config_to_args
    from karma_dmapf.coordinator.demo import command, free_port, wait_for_port
    from karma_dmapf.security.keystore import create

    work = Path(work)
    store = create(work / "keys", world, config.agents)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    secure = ["--keystore", str(store.root)]
    result = work / "result.json"
    out = Live()
    procs: dict[str, subprocess.Popen] = {}
    logs = []

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        logs.append(open(work / f"{name}.log", "wb"))
        procs[name] = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=logs[-1])
        return procs[name]

    lock = threading.Lock()
    seeds: list[tuple[str, bytes]] = []
    ours: dict[bytes, str] = {}  # digest of each fuzzed payload -> who published it
    now = [0]
    sessions = []
    t0 = time.monotonic()
    try:
        wait_for_port(int(endpoint.rsplit(":", 1)[1]),
                      start(keys.HUB_NAME, command("karma-hub") + ["--listen", endpoint, "--world", world] + secure))

        def heard(sample) -> None:
            data = sample.payload.to_bytes()
            digest = hashlib.blake2b(data, digest_size=8).digest()
            with lock:
                who = ours.get(digest)
                key = str(sample.key_expr)
                if who is not None:
                    out.passed_hub[who] = out.passed_hub.get(who, 0) + 1
                    came = out.passed_keys.setdefault(who, {})
                    came[key] = came.get(key, 0) + 1
                    return
                if keys.channel_of(world, key) not in ("all", "to/coordinator", "to/agent"):
                    return
                try:
                    head = msgspec.msgpack.decode(data)
                except msgspec.DecodeError:
                    return
                if head.get("type") == "Tick" and head.get("sender") == COORDINATOR:
                    now[0] = max(now[0], int(head.get("tick", 0)))
                seeds.append((key, data))

        # a reader of every key (the coordinator's certificate reads them all): the seeds, and
        # which of the fuzzed messages got past the hub
        reader = _insider(store, endpoint, world, keys.COORDINATOR_NAME)
        sessions.append(reader)
        reader.declare_subscriber(f"karma/{world}/**", heard)
        start(keys.COORDINATOR_NAME, command("karma-coordinator") + config_to_args(config) + [
            "--agents", str(config.agents), "--world", world, "--connect", endpoint, "--json", str(result),
            "--rate", str(rate)] + secure)
        for aid in range(1, config.agents + 1):
            start(keys.identity(aid), command("karma-agent") + [
                "--id", str(aid), "--world", world, "--connect", endpoint, "--mode", "client",
                "--orphan-timeout", "5"] + secure)

        rng = np.random.default_rng(seed)
        names = {keys.identity(insider): insider, keys.VIEWER_NAME: None}
        liars = {name: _insider(store, endpoint, world, name) for name in names}
        sessions.extend(liars.values())
        agent_name = keys.identity(insider)

        answers = np.random.default_rng(seed + 1)  # Zenoh calls the queryable on a thread of its own

        def traj_answer(query) -> None:  # the insider's own route, mutated, to whoever asks for it
            with lock:
                routes = [s for s in seeds if s[0].endswith("/all") and b"Trajectory" in s[1]]
                if not routes:
                    return
                _, d = _rehome(*routes[int(answers.integers(len(routes)))], agent_name, insider, 10**9)
                _, d = mutate(keys.trajectory(world, insider), d, answers, now[0])
                out.replies += 1
            query.reply(keys.trajectory(world, insider), d)

        liars[agent_name].declare_queryable(keys.trajectory(world, insider), traj_answer)
        coordinator = procs[keys.COORDINATOR_NAME]
        # spread over the run: bursts of 10 from the attack's first tick to the last fifth of the run
        pause = max(0.02, 0.8 * (config.ticks - attack_at) / rate / max(1, messages / 10))
        sent = 0
        while sent < messages and coordinator.poll() is None and time.monotonic() - t0 < timeout:
            with lock:
                ready = now[0] >= attack_at and len(seeds) >= 20
                pool = list(seeds[-2000:]) if ready else []
            if not ready:
                time.sleep(0.02)
                continue
            for _ in range(min(10, messages - sent)):
                name = list(names)[int(rng.integers(len(names)))]
                key, data = pool[int(rng.integers(len(pool)))]
                if rng.random() < 0.8:
                    key, data = _rehome(key, data, name, names[name], 10**9 + sent)
                key, data = mutate(key, data, rng, now[0])
                with lock:
                    ours[hashlib.blake2b(data, digest_size=8).digest()] = name
                try:
                    liars[name].put(key, data)
                except Exception:  # noqa: BLE001 - a key Zenoh refuses to build is one not sent
                    continue
                out.sent[name] = out.sent.get(name, 0) + 1
                sent += 1
            time.sleep(pause)
        try:
            coordinator.wait(timeout=max(1.0, timeout - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            pass
        deadline = time.monotonic() + 10.0  # the agents leave on the coordinator's Finished
        for name, p in procs.items():
            if name != keys.HUB_NAME:
                try:
                    p.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        out.seeds = len(seeds)
    finally:
        for s in sessions:
            try:
                s.close()
            except Exception:  # noqa: BLE001 - closing what may already be gone
                pass
        for name, p in procs.items():
            if p.poll() is None:
                out.stopped.append(name)
                p.terminate()
        for p in procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
    out.exit_codes = {name: p.returncode for name, p in procs.items()}
    out.seconds = time.monotonic() - t0
    if result.exists():
        import json

        try:
            run = json.loads(result.read_text())["runs"][0]
        except (ValueError, KeyError, IndexError):
            return out
        out.result_written = True
        out.violations, out.departed = run.get("violations"), run.get("departed")
        out.rejected = sum(run.get("rejected", {}).values())
        out.faults = list(run.get("faults", []))
    return out
