"""The thin Zenoh layer shared by the agent and coordinator runtimes.

One session per process, explicit endpoints (multicast scouting off unless asked for),
reliable publishers with blocking congestion control (lockstep traffic must not be dropped),
and one inbox queue that the runtime drains on its own thread: brains never see threads.
"""

from __future__ import annotations

import json
import logging
import queue
from dataclasses import dataclass, field

import zenoh

from protocol import keys
from protocol.codec import ProtocolError, decode, encode
from protocol.messages import ALL, COORDINATOR, Message

log = logging.getLogger(__name__)


def zenoh_config(args, mode: str | None = None, default_listen: bool = True) -> zenoh.Config:
    """A zenoh.Config from the common flags (ValueError on a bad --cfg)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode or args.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(args.multicast_scouting)))
    if args.no_gossip:
        conf.insert_json5("scouting/gossip/enabled", "false")
    listen = args.listen or (["tcp/127.0.0.1:0"] if default_listen and (mode or args.mode) != "client" else [])
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.connect:
        # keep trying in the background: processes of a world may start in any order
        conf.insert_json5("connect/exit_on_failure", "false")
    if args.lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", json.dumps(args.lease_ms))
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--cfg takes KEY:JSON, got {item!r}")
        try:
            conf.insert_json5(key, value)
        except Exception as exc:  # zenoh reports unknown keys and bad values as ZError
            raise ValueError(f"--cfg {item!r}: {exc}") from None
    return conf


@dataclass
class Counters:
    """What a runtime saw on the wire."""

    received: int = 0
    sent: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    rejected: int = 0
    foreign: int = 0
    duplicates: int = 0
    echoes: int = 0  # own broadcasts heard back (Zenoh delivers them to the local subscriber)
    by_type: dict[str, int] = field(default_factory=dict)

    def totals(self) -> dict[str, int]:
        """Every counter but the per-type table."""
        return {k: v for k, v in vars(self).items() if k != "by_type"}


class Dedup:
    """Remembers (sender, sequence) pairs. A sender's messages on different keys may arrive in
    any order, so a duplicate is a pair seen before, not a number below the last one."""

    def __init__(self, window: int = 100_000) -> None:
        self.window = window
        self._seen: dict[int, set[int]] = {}
        self._top: dict[int, int] = {}

    def first_time(self, sender: int, seq: int) -> bool:
        """True the first time a pair is offered (sequence 0, unsequenced, always passes)."""
        if seq <= 0:
            return True
        seen = self._seen.setdefault(sender, set())
        top = self._top.get(sender, 0)
        if seq in seen or seq <= top - self.window:
            return False
        seen.add(seq)
        if seq > top:
            self._top[sender] = seq
            if len(seen) > 2 * self.window:
                floor = seq - self.window
                self._seen[sender] = {x for x in seen if x > floor}
        return True


class Link:
    """A Zenoh session for one process of one world: inbox, publishers, presence."""

    def __init__(self, world: str, me: int, config: zenoh.Config) -> None:
        self.world = keys.check_world(world)
        self.me = me
        self.session = zenoh.open(config)
        self.inbox: queue.Queue = queue.Queue()
        self.counters = Counters()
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

    def decode(self, data: bytes, run: str | None) -> Message | None:
        """A message for this run, or None (logged and counted) for anything else."""
        self.counters.received += 1
        self.counters.bytes_received += len(data)
        try:
            msg = decode(data)
        except ProtocolError as exc:
            self.counters.rejected += 1
            log.warning("rejected a message: %s", exc)
            return None
        if run is not None and msg.run != run:
            self.counters.foreign += 1
            return None
        if msg.sender == self.me:
            self.counters.echoes += 1
            return msg
        name = type(msg).__name__
        self.counters.by_type[name] = self.counters.by_type.get(name, 0) + 1
        return msg

    # ------------------------------------------------------------------ sending
    def key_of(self, dest: int) -> str:
        """The key expression a destination maps to."""
        if dest == ALL:
            return keys.everyone(self.world)
        if dest == COORDINATOR:
            return keys.coordinator(self.world)
        return keys.agent(self.world, dest)

    def send(self, dest: int, msg: Message) -> None:
        """Publish one message (reliable, blocking when the network is congested)."""
        self.put(self.key_of(dest), encode(msg))

    def put(self, key: str, data: bytes) -> None:
        """Publish bytes on a key with the same guarantees (nothing dropped under load)."""
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                 reliability=zenoh.Reliability.RELIABLE, express=True)
            self._pubs[key] = pub
        self.counters.sent += 1
        self.counters.bytes_sent += len(data)
        pub.put(data)

    def send_all(self, envelopes) -> None:
        """Publish a brain's outgoing envelopes in order."""
        for dest, msg in envelopes:
            self.send(dest, msg)

    # ------------------------------------------------------------------ presence and queries
    def declare_token(self, key: str) -> None:
        """A liveliness token held for the life of the link."""
        self._tokens.append(self.session.liveliness().declare_token(key))

    def serve(self, key: str, answer) -> None:
        """A queryable: ``answer()`` returns bytes or None (no reply)."""
        def on_query(query) -> None:
            data = answer()
            if data is not None:
                query.reply(key, data)
        self._queryables.append(self.session.declare_queryable(key, on_query))

    def fetch(self, key: str | list[str], timeout: float = 1.0) -> list[bytes]:
        """Replies of a query, or of several asked at once (possibly none): the wait is the
        longest one's, not their sum, when some queryable cannot be reached yet."""
        pending = [self.session.get(k, timeout=timeout) for k in ([key] if isinstance(key, str) else key)]
        out = []
        for replies in pending:
            for reply in replies:
                if reply.ok is not None:
                    out.append(reply.ok.payload.to_bytes())
        return out

    def query(self, key: str | list[str], run: str | None, timeout: float = 1.0) -> list[Message]:
        """The decoded replies of a query for this run (bad ones are logged and counted)."""
        out = []
        for data in self.fetch(key, timeout):
            msg = self.decode(data, run)
            if msg is not None:
                out.append(msg)
        return out

    def close(self) -> None:
        """Undeclare everything and close the session."""
        for t in self._tokens:
            t.undeclare()
        self.session.close()
