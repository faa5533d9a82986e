"""The one codec: msgpack on the wire, with one error for anything that is not ours."""

from __future__ import annotations

import json
import operator
from functools import reduce

import msgspec

from karma_dmapf.engine.results import TickRecord
from karma_dmapf.protocol.messages import PROTOCOL_VERSION, AnyMessage, Message


class ProtocolError(ValueError):
    """A message that cannot be decoded, is of the wrong shape, or speaks another version."""


#: The largest message decoded: a Start with the largest map and a thousand robots' poses is
#: about 1 MB; anything beyond is refused before a byte of it is parsed.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024


class ForbiddenKind(ProtocolError):
    """A message of one of our kinds, but of none its key carries (see :class:`Kinds`): only its
    header was read, never the message built."""

    def __init__(self, kind: str, sender: int, run: str) -> None:
        super().__init__(f"a {kind} where it does not travel")
        self.kind, self.sender, self.run = kind, sender, run


class _Header(msgspec.Struct):
    """What a refusal of a forbidden kind needs to know of a message, and no more."""

    type: str
    sender: int = -1
    run: str = ""


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(AnyMessage)
_header_decoder = msgspec.msgpack.Decoder(_Header)
_NAMES = frozenset(t.__name__ for t in AnyMessage.__args__)


class Kinds:
    """A decoder of only some kinds of message, prepared once: the union of those kinds, so that
    a message of another kind fails on its tag before any of its fields is built."""

    def __init__(self, kinds) -> None:
        self.kinds = frozenset(kinds)
        self.names = frozenset(k.__name__ for k in self.kinds)
        self.decoder = msgspec.msgpack.Decoder(reduce(operator.or_, sorted(self.kinds, key=lambda k: k.__name__)))
_record_decoder = msgspec.msgpack.Decoder(TickRecord)
_records_decoder = msgspec.msgpack.Decoder(list[TickRecord])


def encode(msg: Message) -> bytes:
    """Bytes of a message."""
    return _encoder.encode(msg)


def decode(data: bytes, only: Kinds | None = None) -> Message:
    """A message from bytes, or :class:`ProtocolError` naming what is wrong (never another exception:
    whatever a payload makes the decoder raise, a recursion or memory error included, is this one).
    With ``only``, a message of one of our kinds outside it is :class:`ForbiddenKind`."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"a message of {len(data)} bytes (at most {MAX_MESSAGE_BYTES})")
    try:
        msg = (_decoder if only is None else only.decoder).decode(data)
    except msgspec.ValidationError as exc:
        if only is not None:
            _forbidden(data, only)
        raise ProtocolError(f"malformed message: {str(exc)[:200]}") from None
    except msgspec.DecodeError as exc:
        raise ProtocolError(f"undecodable message: {str(exc)[:200]}") from None
    except Exception as exc:  # noqa: BLE001 - a payload must never raise anything but ProtocolError
        raise ProtocolError(f"undecodable message ({type(exc).__name__})") from None
    if msg.v != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {msg.v} is not {PROTOCOL_VERSION}")
    return msg


def _forbidden(data: bytes, only: Kinds) -> None:
    """Raise :class:`ForbiddenKind` if ``data`` failed ``only`` for its kind alone (read from the
    header: on this path only, so an admitted message is parsed once)."""
    try:
        head = _header_decoder.decode(data)
    except Exception:  # noqa: BLE001 - not even a header: the caller's malformed message
        return
    if head.type in _NAMES and head.type not in only.names:
        raise ForbiddenKind(head.type, head.sender, head.run)


def encode_record(record: TickRecord) -> bytes:
    """Bytes of a tick's event record (published for viewers)."""
    return _encoder.encode(record)


def decode_record(data: bytes) -> TickRecord:
    """A tick's event record from bytes, or :class:`ProtocolError`."""
    try:
        return _record_decoder.decode(data)
    except msgspec.DecodeError as exc:  # ValidationError is a DecodeError
        raise ProtocolError(f"malformed event record: {exc}") from None


def decode_records(data: bytes) -> list[TickRecord]:
    """A list of event records (the history queryable's answer), or :class:`ProtocolError`."""
    try:
        return _records_decoder.decode(data)
    except msgspec.DecodeError as exc:
        raise ProtocolError(f"malformed event history: {exc}") from None


_json = msgspec.json.Encoder()


def record_line(policy: str, seed: int, record: TickRecord) -> str:
    """One line of an event-record file (JSON Lines), as karma-sim and the coordinator write it."""
    return json.dumps({"policy": policy, "seed": seed, "record": json.loads(_json.encode(record))}) + "\n"
