"""The thin Zenoh layer shared by the agent and coordinator runtimes.

One session per process, explicit endpoints (multicast scouting off unless asked for),
reliable publishers with blocking congestion control (lockstep traffic must not be dropped),
and one inbox queue that the runtime drains on its own thread: brains never see threads.
"""

from __future__ import annotations

import hashlib
import json
import logging
import queue
import re
import time
from dataclasses import dataclass, field

import zenoh

from karma_dmapf.protocol import keys
from karma_dmapf.protocol.checks import ADDRESSED, Refusals, World, problem
from karma_dmapf.protocol.codec import ProtocolError, decode, encode
from karma_dmapf.protocol.messages import Message

log = logging.getLogger(__name__)


def zenoh_error(exc: BaseException) -> str:
    """A Zenoh error as one readable line (without the paths into Zenoh's Rust source)."""
    text = " ".join(str(exc).split())
    text = re.sub(r",? ?location: Some\(Location \{[^}]*\}\)", "", text)
    text = re.sub(r" at /\S+?\.rs:\d+\.?", "", text)
    m = re.search(r'msg: "(.*?)"', text)
    return (m.group(1) if m else text).rstrip(".") or type(exc).__name__


def _insert(conf: zenoh.Config, key: str, value: str, what: str) -> None:
    try:
        conf.insert_json5(key, value)
    except Exception as exc:  # zenoh reports unknown keys and bad values as ZError
        raise ValueError(f"{what}: {zenoh_error(exc)}") from None


def zenoh_config(args, mode: str | None = None, default_listen: bool = True,
                 identity: str | None = None) -> zenoh.Config:
    """A zenoh.Config from the common flags (ValueError naming the flag on anything Zenoh refuses).
    ``identity`` is this process's name in the world (its certificate's, with ``--keystore``)."""
    conf = zenoh.Config()
    mode = mode or args.mode
    keystore = getattr(args, "keystore", None)
    if keystore is None:
        _refuse_open_listening(args, mode, identity)
    _insert(conf, "mode", json.dumps(mode), "--mode")
    _insert(conf, "scouting/multicast/enabled", json.dumps(bool(args.multicast_scouting)), "--multicast-scouting")
    if args.no_gossip:
        _insert(conf, "scouting/gossip/enabled", "false", "--no-gossip")
    scheme = "tls" if keystore else "tcp"
    listen = args.listen or ([f"{scheme}/127.0.0.1:0"] if default_listen and mode != "client" else [])
    _insert(conf, "listen/endpoints", json.dumps(listen), "--listen")
    _insert(conf, "connect/endpoints", json.dumps(args.connect), "--connect")
    if args.connect:
        # keep trying in the background: processes of a world may start in any order
        _insert(conf, "connect/exit_on_failure", "false", "--connect")
    if args.lease_ms is not None:
        _insert(conf, "transport/link/tx/lease", json.dumps(args.lease_ms), "--lease-ms")
    if keystore is not None:
        _secure(conf, keystore, args.world, identity, mode, listen, args.connect)
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--cfg takes KEY:JSON, got {item!r}")
        _insert(conf, key, value, f"--cfg {item!r}")
    return conf


def _refuse_open_listening(args, mode: str, identity: str | None) -> None:
    """A coordinator or hub listening beyond this machine without security would let anyone
    who reaches it join the world as any robot: refused, unless the user says --insecure."""
    from karma_dmapf.cli.options import is_loopback

    if identity not in (keys.COORDINATOR_NAME, keys.HUB_NAME) or getattr(args, "insecure", False):
        return
    for ep in args.listen:
        if not is_loopback(ep):
            raise ValueError(f"listening on {ep} without security would let anyone who reaches it speak for "
                             "any robot: give --keystore DIR (karma-keystore create), or --insecure to accept that")


def _secure(conf: zenoh.Config, root: str, world: str, identity: str | None, mode: str, listen, connect) -> None:
    """Mutual TLS with this identity's enclave, tls/ only, and the world's access control."""
    from karma_dmapf.security.keystore import KeystoreError, load

    try:
        store = load(root)
        if store.world != world:
            raise KeystoreError(f"the keystore {root} is for world {store.world!r}, not {world!r}")
        if identity is None:
            raise KeystoreError("this process has no identity in a secured world")
        cert, key = store.enclave(identity)
    except KeystoreError as exc:
        raise ValueError(f"--keystore: {exc}") from None
    for ep in list(listen) + list(connect):
        if not ep.startswith("tls/"):
            raise ValueError(f"a secured world speaks tls/ only, not {ep}")
    tls = {"root_ca_certificate": str(store.ca), "enable_mtls": True,
           "listen_private_key": str(key), "listen_certificate": str(cert),
           "connect_private_key": str(key), "connect_certificate": str(cert)}
    _insert(conf, "transport/link/tls", json.dumps(tls), "--keystore")
    _insert(conf, "transport/link/protocols", json.dumps(["tls"]), "--keystore")
    acl = store.acl if mode == "router" else store.mesh_acl if mode == "peer" else None
    if acl is not None:  # a client is held to the rules by the hub it connects to
        _insert(conf, "access_control", acl.read_text(encoding="utf-8"), "--keystore")


@dataclass
class Counters:
    """What a runtime saw on the wire."""

    received: int = 0
    sent: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    rejected: int = 0  # turned away: undecodable, from the wrong key, not fitting the world (see Refusals)
    foreign: int = 0  # of another run
    duplicates: int = 0
    echoes: int = 0  # own broadcasts heard back (Zenoh delivers them to the local subscriber)
    by_type: dict[str, int] = field(default_factory=dict)

    def totals(self) -> dict[str, int]:
        """Every counter but the per-type table."""
        return {k: v for k, v in vars(self).items() if k != "by_type"}


class Dedup:
    """Remembers the messages seen, as (sender, sequence, digest of the bytes). A sender's
    messages on different keys may arrive in any order, so a duplicate is a message seen before,
    not a number below the last one; and a message that merely reuses another's number, or jumps
    far ahead, is no duplicate of anything (someone else's forgery cannot make real messages
    look like repeats). The oldest entries are forgotten beyond ``window`` per sender."""

    def __init__(self, window: int = 100_000) -> None:
        self.window = window
        self._seen: dict[int, dict[tuple[int, bytes], None]] = {}  # insertion-ordered

    def first_time(self, sender: int, seq: int, data: bytes = b"") -> bool:
        """True the first time a message is offered (sequence 0, unsequenced, always passes)."""
        if seq <= 0:
            return True
        seen = self._seen.setdefault(sender, {})
        key = (seq, hashlib.blake2b(data, digest_size=8).digest())
        if key in seen:
            return False
        seen[key] = None
        if len(seen) > self.window:
            del seen[next(iter(seen))]
        return True


class Gate:
    """What a process lets through to its brain: no Zenoh in it, so that tests and the fuzzer
    drive exactly the runtime's admission."""

    def __init__(self, world: str, me: int, counters: Counters, refusals: Refusals) -> None:
        self.world, self.me, self.counters, self.refusals = world, me, counters, refusals
        self.dims: World | None = None  # the run's dimensions, once known: messages must fit them
        self.dedup = Dedup()
        self.own: dict[bytes, None] = {}  # digests of what this process sent lately (its echoes)

    def sent(self, data: bytes) -> None:
        """Remember a message this process sent (its echo is no forgery)."""
        self.own[hashlib.blake2b(data, digest_size=8).digest()] = None
        if len(self.own) > 100_000:
            del self.own[next(iter(self.own))]

    def admit(self, key: str, data: bytes, run: str | None) -> Message | None:
        """The message in ``data`` if it may reach the brain; None (counted, and logged once per
        sender, kind and reason) if it is undecodable, of another run, from another sender than
        the one its key names, in this process's name without being its own, a repeat, or does
        not fit the run (:func:`protocol.checks.problem`)."""
        c = self.counters
        c.received += 1
        c.bytes_received += len(data)
        named = keys.sender_of(self.world, key)
        try:
            msg = decode(data)
        except ProtocolError as exc:
            return self.refuse("?", -1 if named is None else named, "decode", str(exc))
        if run is not None and msg.run != run:
            c.foreign += 1
            return None
        kind = type(msg).__name__
        if named != msg.sender:
            return self.refuse(kind, msg.sender, "key", f"it came on {key}")
        if msg.sender == self.me:
            if hashlib.blake2b(data, digest_size=8).digest() in self.own:
                c.echoes += 1
                return None
            return self.refuse(kind, msg.sender, "impersonation", "a message in this process's name it never sent")
        if not self.dedup.first_time(msg.sender, msg.seq, data):
            c.duplicates += 1
            return None
        broadcast = None if key.endswith("/traj") or key.endswith("/start") else key.endswith("/all")
        receiver = keys.receiver_of(self.world, key)
        if receiver is not None and receiver != self.me and type(msg) not in ADDRESSED:
            # only negotiations are overheard (by the coordinator): anything else on another's key is not for this one
            return self.refuse(kind, msg.sender, "address", f"it came on {key}")
        bad = problem(msg, self.dims, receiver, broadcast)
        if bad is not None:
            return self.refuse(kind, msg.sender, *bad)
        c.by_type[kind] = c.by_type.get(kind, 0) + 1
        return msg

    def refuse(self, kind: str, sender: int, reason: str, detail: str = "") -> None:
        """Turn a message away, counted."""
        self.counters.rejected += 1
        self.refusals.refuse(kind, sender, reason, detail)
        return None


class Link:
    """A Zenoh session for one process of one world: inbox, publishers, presence."""

    def __init__(self, world: str, me: int, config: zenoh.Config, name: str | None = None) -> None:
        self.world = keys.check_world(world)
        self.me = me
        self._joins = config.get_json("connect/endpoints") not in ("[]", "null", "")  # it connects to someone
        self.session = zenoh.open(config)
        self.inbox: queue.Queue = queue.Queue()
        self.counters = Counters()
        self.refusals = Refusals(name or keys.identity(me))
        self.gate = Gate(self.world, me, self.counters, self.refusals)
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs = []
        self._tokens = []
        self._queryables = []

    # ------------------------------------------------------------------ receiving
    def subscribe(self, key: str) -> None:
        """Deliver every sample on ``key`` into the inbox."""
        self._subs.append(self.session.declare_subscriber(key, self._on_sample))

    def _on_sample(self, sample) -> None:
        self.inbox.put(("msg", str(sample.key_expr), sample.payload.to_bytes()))

    def watch_liveliness(self, pattern: str) -> None:
        """Deliver liveliness appearances and disappearances into the inbox."""
        def on(sample) -> None:
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            self.inbox.put((kind, str(sample.key_expr), b""))
        self._subs.append(self.session.liveliness().declare_subscriber(pattern, on, history=True))

    def admit(self, key: str, data: bytes, run: str | None) -> Message | None:
        """The message in ``data`` if it may reach the brain (see :meth:`Gate.admit`)."""
        return self.gate.admit(key, data, run)

    # ------------------------------------------------------------------ sending
    def send(self, dest: int, msg: Message) -> None:
        """Publish one message (reliable, blocking when the network is congested) under this
        process's own prefix."""
        self.put(keys.outbox(self.world, self.me, dest), encode(msg))

    def put(self, key: str, data: bytes) -> None:
        """Publish bytes on a key with the same guarantees (nothing dropped under load)."""
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                 reliability=zenoh.Reliability.RELIABLE, express=True)
            self._pubs[key] = pub
        self.counters.sent += 1
        self.counters.bytes_sent += len(data)
        self.gate.sent(data)
        pub.put(data)

    def send_all(self, envelopes) -> None:
        """Publish a brain's outgoing envelopes in order."""
        for dest, msg in envelopes:
            self.send(dest, msg)

    # ------------------------------------------------------------------ presence and queries
    def declare_token(self, key: str) -> None:
        """A liveliness token held for the life of the link."""
        self._tokens.append(self.session.liveliness().declare_token(key))

    def connected(self, timeout: float = 3.0) -> bool:
        """Wait until this session reaches another (a peer or a router), for at most ``timeout`` s."""
        deadline = time.monotonic() + timeout
        info = self.session.info
        while not (list(info.peers_zid()) or list(info.routers_zid())):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def present(self, key: str, timeout: float = 1.0, linger: float = 0.0) -> bool:
        """Whether a liveliness token on ``key`` is alive somewhere in the network (and stays so
        for ``linger`` seconds: one whose process just died disappears within them)."""
        if not self._joins or not self.connected():
            return False  # nobody to ask: no world yet, so nobody in it either
        time.sleep(0.3)  # the tokens the others hold reach a new session as it links up
        deadline = time.monotonic() + linger
        while True:
            if not any(reply.ok is not None for reply in self.session.liveliness().get(key, timeout=timeout)):
                return False
            if time.monotonic() >= deadline:
                return True
            time.sleep(0.2)

    def serve(self, key: str, answer) -> None:
        """A queryable: ``answer()`` returns bytes or None (no reply)."""
        def on_query(query) -> None:
            data = answer()
            if data is not None:
                query.reply(key, data)
        self._queryables.append(self.session.declare_queryable(key, on_query))

    def fetch(self, key: str | list[str], timeout: float = 1.0) -> list[tuple[str, bytes]]:
        """(key, bytes) of the replies of a query, or of several asked at once (possibly none):
        the wait is the longest one's, not their sum, when some queryable cannot be reached yet."""
        pending = [self.session.get(k, timeout=timeout) for k in ([key] if isinstance(key, str) else key)]
        out = []
        for replies in pending:
            for reply in replies:
                if reply.ok is not None:
                    out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def query(self, key: str | list[str], run: str | None, timeout: float = 1.0) -> list[Message]:
        """The admitted replies of a query for this run (bad ones are logged and counted)."""
        out = []
        for reply_key, data in self.fetch(key, timeout):
            msg = self.admit(reply_key, data, run)
            if msg is not None:
                out.append(msg)
        return out

    def close(self) -> None:
        """Undeclare everything and close the session."""
        for t in self._tokens:
            t.undeclare()
        self.session.close()
