"""The one codec: msgpack on the wire, with one error for anything that is not ours."""

from __future__ import annotations

import json

import msgspec

from karma_dmapf.engine.results import TickRecord
from karma_dmapf.protocol.messages import PROTOCOL_VERSION, AnyMessage, Message


class ProtocolError(ValueError):
    """A message that cannot be decoded, is of the wrong shape, or speaks another version."""


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(AnyMessage)
_record_decoder = msgspec.msgpack.Decoder(TickRecord)
_records_decoder = msgspec.msgpack.Decoder(list[TickRecord])


def encode(msg: Message) -> bytes:
    """Bytes of a message."""
    return _encoder.encode(msg)


def decode(data: bytes) -> Message:
    """A message from bytes, or :class:`ProtocolError` naming what is wrong."""
    try:
        msg = _decoder.decode(data)
    except msgspec.ValidationError as exc:
        raise ProtocolError(f"malformed message: {exc}") from None
    except msgspec.DecodeError as exc:
        raise ProtocolError(f"undecodable message: {exc}") from None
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
