"""The thin Zenoh layer shared by the agent and coordinator runtimes.

One session per process, explicit endpoints (multicast scouting off unless asked for),
reliable publishers with blocking congestion control (lockstep traffic must not be dropped),
and one inbox queue that the runtime drains on its own thread: brains never see threads.
What arrives is admitted by :class:`protocol.gate.Gate`, the Zenoh-free part the simulator
shares; how the session is configured from the command line is the programs' business
(``cli/zenoh.py``).
"""

from __future__ import annotations

import collections
import queue
import time

import zenoh

from karma_dmapf.protocol import keys
from karma_dmapf.protocol.checks import Refusals
from karma_dmapf.protocol.codec import encode
from karma_dmapf.protocol.gate import Counters, Gate
from karma_dmapf.protocol.messages import Message

#: What a link keeps of what it sent, to publish again after a hub restart: the last seconds
#: (all of it while the hub is away), at most this many messages.
RESEND_WINDOW = 10.0
RESEND_MAX = 200_000
#: Messages sent this long before the hub was found gone may have died with it.
RESEND_MARGIN = 2.0
#: When, after the hub is back, to publish them again: the others reconnect at their own pace
#: (0.5-1 s with cli/zenoh.py's RECONNECT), and a repeat is dropped by its receiver.
RESEND_AFTER = (0.3, 1.5, 4.0)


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
        # What this process published lately, to publish again once a restarted hub is back:
        # whatever was on its way through the old one is lost, and receivers drop what they had.
        self._sent: collections.deque[tuple[float, str, bytes]] = collections.deque()
        self._had_router = False  # whether this session ever reached a router (a hub)
        self.hub_lost_at: float | None = None  # since when the hub is out of reach
        self._resend_from: float | None = None  # while the hub is away and a while after: keep all since
        self._resends: list[float] = []  # when to publish again (others come back at their own pace)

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
            # a token that vanishes with this session's way to its hub says nothing of its process
            down = self.hub_down()  # (and a token seen arriving tells that the session has its hub)
            self.inbox.put((kind, str(sample.key_expr), b"hub" if kind == "gone" and down else b""))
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
        now = time.monotonic()
        sent = self._sent
        sent.append((now, key, data))
        keep = now - RESEND_WINDOW if self._resend_from is None else min(now - RESEND_WINDOW, self._resend_from)
        while sent and (sent[0][0] < keep or len(sent) > RESEND_MAX):
            sent.popleft()
        pub.put(data)

    def send_all(self, envelopes) -> None:
        """Publish a brain's outgoing envelopes in order."""
        for dest, msg in envelopes:
            self.send(dest, msg)

    # ------------------------------------------------------------------ a hub that restarts
    def hub_down(self) -> bool:
        """Whether this session has lost the router (hub) it had reached; a session that never
        had one (a peer of a mesh, the listening coordinator) never loses it."""
        if list(self.session.info.routers_zid()):
            self._had_router = True
            return False
        return self._had_router

    def watch_hub(self) -> str | None:
        """"lost" when the hub has just gone out of reach, "back" when it is reached again (what was
        sent since shortly before it went is then published again), else None. Call it often."""
        down, now = self.hub_down(), time.monotonic()
        if down and self.hub_lost_at is None:
            self.hub_lost_at, self._resend_from, self._resends = now, now - RESEND_MARGIN, []
            return "lost"
        if not down and self.hub_lost_at is not None:
            self.hub_lost_at = None
            self._resends = [now + d for d in RESEND_AFTER]
            return "back"
        if self._resends and now >= self._resends[0]:
            self._resends.pop(0)
            self.resend_since(self._resend_from)
            if not self._resends:
                self._resend_from = None
        return None

    def resend_since(self, t: float) -> int:
        """Publish again what was sent since ``t`` (receivers drop repeats: Gate's duplicates); how many."""
        again = [(key, data) for when, key, data in self._sent if when >= t]
        for key, data in again:
            self._pubs[key].put(data)
        return len(again)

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

    def alive_now(self, key: str, timeout: float = 0.5) -> bool:
        """Whether a liveliness token on ``key`` is alive in the network right now (one query)."""
        return any(reply.ok is not None for reply in self.session.liveliness().get(key, timeout=timeout))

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
