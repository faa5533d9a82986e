"""The one codec: msgpack on the wire, with one error for anything that is not ours."""

from __future__ import annotations

import json

import msgspec

from karma_dmapf.engine.results import TickRecord
from karma_dmapf.protocol.messages import PROTOCOL_VERSION, AnyMessage, Message


class ProtocolError(ValueError):
    """A message that cannot be decoded, is of the wrong shape, or speaks another version."""


#: The largest message decoded: a Start with the largest map and a thousand robots' poses is
#: about 1 MB; anything beyond is refused before a byte of it is parsed.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(AnyMessage)
_record_decoder = msgspec.msgpack.Decoder(TickRecord)
_records_decoder = msgspec.msgpack.Decoder(list[TickRecord])


def encode(msg: Message) -> bytes:
    """Bytes of a message."""
    return _encoder.encode(msg)


def decode(data: bytes) -> Message:
    """A message from bytes, or :class:`ProtocolError` naming what is wrong (never another exception:
    whatever a payload makes the decoder raise, a recursion or memory error included, is this one)."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"a message of {len(data)} bytes (at most {MAX_MESSAGE_BYTES})")
    try:
        msg = _decoder.decode(data)
    except msgspec.ValidationError as exc:
        raise ProtocolError(f"malformed message: {str(exc)[:200]}") from None
    except msgspec.DecodeError as exc:
        raise ProtocolError(f"undecodable message: {str(exc)[:200]}") from None
    except Exception as exc:  # noqa: BLE001 - a payload must never raise anything but ProtocolError
        raise ProtocolError(f"undecodable message ({type(exc).__name__})") from None
    if msg.v != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {msg.v} is not {PROTOCOL_VERSION}")
    return msg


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
