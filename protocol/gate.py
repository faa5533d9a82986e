"""What a process lets through to its brain: the admission every received message passes.

No Zenoh here, so that the runtimes' link, the simulator's bus (``simulate(wire=True)``), the
tests and the fuzzer all drive exactly the same admission.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

from karma_dmapf.protocol import keys
from karma_dmapf.protocol.checks import ADDRESSED, SENDS, Refusals, World, problem, role
from karma_dmapf.protocol.codec import ForbiddenKind, Kinds, ProtocolError, decode
from karma_dmapf.protocol.messages import Message

#: The longest key a message may come on (ours are a few dozen characters).
MAX_KEY = 256
#: Before its run is known (an agent before its Start), the senders a process takes messages
#: from: ids up to this. Every table kept per sender is bounded by the run's identities, this
#: before them; a larger world's robots above it are fetched once the run is known.
EARLY_SENDERS = 10_000
#: Per (role of the writer, channel of the key): a decoder of just the kinds that role sends there.
_KINDS = {route: Kinds(kinds) for route, kinds in SENDS.items()}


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
    """What one process lets through to its brain (one gate per receiver: its duplicates, echoes
    and counters are its own)."""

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
        try:
            return self._admit(key, data, run)
        except Exception as exc:  # noqa: BLE001 - no payload may end the process: contained, counted
            return self.refuse("?", -1, "error", f"{type(exc).__name__} while admitting a message on {key[:80]}")

    def member(self, sender: int) -> bool:
        """Whether ``sender`` is an identity of the run (before it is known: a bounded range of ids)."""
        return 0 <= sender <= (self.dims.agents if self.dims is not None else EARLY_SENDERS)

    def _admit(self, key: str, data: bytes, run: str | None) -> Message | None:
        c = self.counters
        # who wrote it, from the key alone, before a byte of the payload is parsed; a key of no
        # identity of the run is refused without a table entry of its own (counted as sender -1)
        if len(key) > MAX_KEY:
            return self.refuse("?", -1, "key", f"a key of {len(key)} characters")
        named = keys.sender_of(self.world, key)
        if named is None or not self.member(named):
            return self.refuse("?", -1, "key", f"no identity of this run writes {key[:80]}")
        # and what its role sends on that key: a key that carries nothing of it is refused unread,
        # and the payload is decoded as one of those kinds only
        only = _KINDS.get((role(named), keys.channel_of(self.world, key)))
        if only is None:
            return self.refuse("?", named, "key", f"no message of {keys.identity(named)} travels on {key[:80]}")
        mine = named == self.me and hashlib.blake2b(data, digest_size=8).digest() in self.own
        if mine:  # known by its bytes: nothing to decode
            c.echoes += 1
            return None
        try:
            msg = decode(data, only)
        except ForbiddenKind as exc:
            return self._forbidden(exc, named, key, run)
        except ProtocolError as exc:
            return self.refuse("?", named, "decode", str(exc))
        if run is not None and msg.run != run:
            c.foreign += 1
            return None
        kind = type(msg).__name__
        if named != msg.sender:
            return self.refuse(kind, self._claimed(msg.sender), "key", f"it came on {key}")
        if msg.sender == self.me:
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

    def _forbidden(self, exc: ForbiddenKind, named: int, key: str, run: str | None) -> None:
        """A kind its key does not carry, refused as a decoded one would be: another run's is
        dropped, one naming another sender than its key is refused for that, and the rest for
        their kind (what its writer's role never sends there)."""
        if run is not None and exc.run != run:
            self.counters.foreign += 1
            return None
        if exc.sender != named:
            return self.refuse(exc.kind, self._claimed(exc.sender), "key", f"it came on {key[:80]}")
        if named == self.me:
            return self.refuse(exc.kind, named, "impersonation", "a message in this process's name it never sent")
        receiver = keys.receiver_of(self.world, key)
        if receiver is not None and receiver != self.me:
            # on another's key, as a decoded one: overheard, but not for this one
            return self.refuse(exc.kind, named, "address", f"it came on {key[:80]}")
        return self.refuse(exc.kind, named, "kind", f"{keys.identity(named)} sends no {exc.kind} on {key[:80]}")

    def _claimed(self, sender: int) -> int:
        """Whom a refusal is counted against when a message names another sender than its key:
        the one it names if that is an identity of the run, else -1 (no table entry per invented id)."""
        return sender if self.member(sender) else -1

    def refuse(self, kind: str, sender: int, reason: str, detail: str = "") -> None:
        """Turn a message away, counted."""
        self.counters.rejected += 1
        self.refusals.refuse(kind, sender, reason, detail)
        return None
