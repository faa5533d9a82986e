"""The coordinator's journal: what a restarted coordinator resumes a run from (DESIGN.md "Faults").

A JSON Lines file, one object per line, written and flushed before the messages it makes
possible go out (a Tick is never sent before the tick before it is journaled):

* a ``header`` (the run id, the world and the configuration), once;
* an ``incarnation`` each time a coordinator takes the run over (its epoch numbers its
  messages, so agents tell a restarted coordinator's orders from the old one's);
* per finished tick an ``entry``: the tick's event record, the tasks delivered and lost in it,
  the coordinator's state at the end of the tick (:class:`~coordinator.state.CoordinatorState`,
  the very struct the brain runs on), and the orders that go out in the same breath as the next
  Tick;
* ``sealed``, once the run's result is written: there is nothing left to resume.

The keyed random streams need no saved state: a resumed coordinator derives the same draws
again.
"""

from __future__ import annotations

import os

import msgspec

from karma_dmapf.coordinator.state import CoordinatorState
from karma_dmapf.engine.results import TickRecord
from karma_dmapf.engine.tasks import TaskRecord
from karma_dmapf.protocol import messages as m

JOURNAL_VERSION = 3  # 3: protocol 3 (fleet vectors) in the resent orders


class JournalError(ValueError):
    """A journal that cannot be resumed from (missing, foreign, or damaged before its end)."""


class Header(msgspec.Struct, tag="header"):
    """What run this journal belongs to."""

    run: str
    world: str
    config: dict
    version: int = JOURNAL_VERSION


class Incarnation(msgspec.Struct, tag="incarnation"):
    """A coordinator took the run over; its messages are numbered from ``epoch`` * EPOCH_SEQ."""

    epoch: int


class Sealed(msgspec.Struct, tag="sealed"):
    """The run ended and its result was written."""


class Entry(msgspec.Struct, tag="entry"):
    """One finished tick. ``resend``: the tick's last orders, which went out with the next Tick
    after this entry was written (a Release, a Gone): a successor sends them again."""

    record: TickRecord
    delivered: list[TaskRecord]
    lost: list[TaskRecord]
    checkpoint: CoordinatorState
    resend: list[tuple[int, m.AnyMessage]] = []


Line = Header | Incarnation | Entry | Sealed

#: Sequence numbers of one incarnation start at epoch * EPOCH_SEQ: never reused by a successor.
EPOCH_SEQ = 1_000_000_000

_encoder = msgspec.json.Encoder()
_decoder = msgspec.json.Decoder(Line)


class Resumed(msgspec.Struct):
    """A journal read back: its header, the next epoch and every finished tick."""

    header: Header
    epoch: int
    entries: list[Entry]
    good_bytes: int  # the length of the intact part (a torn last line is cut off)
    sealed: bool = False  # the run is over


def load(path: str) -> Resumed:
    """Read a journal; a last line torn by a crash is dropped, any other damage is an error."""
    if os.path.exists(path) and not os.path.isfile(path):
        raise JournalError(f"the journal {path} is not a regular file")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise JournalError(f"cannot read the journal {path}: {exc.strerror or exc}") from None
    header, epochs, entries, sealed = None, 0, [], False
    pos, good, lineno = 0, 0, 0
    while pos < len(data):
        end = data.find(b"\n", pos)
        torn = end < 0
        line = data[pos:] if torn else data[pos:end]
        lineno += 1
        try:
            item = _decoder.decode(line)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            if torn:
                break  # the write a crash interrupted: nothing after it was ever sent
            raise JournalError(f"{path}, line {lineno}: {exc}") from None
        if torn:
            break  # complete JSON but no newline: it may still be cut short; treat as torn
        pos = good = end + 1
        if isinstance(item, Header):
            if header is not None:
                raise JournalError(f"{path}, line {lineno}: a second header")
            if item.version != JOURNAL_VERSION:
                raise JournalError(f"{path}: journal version {item.version}, this program reads "
                                   f"{JOURNAL_VERSION}")
            if not item.run:
                # a successor takes the run id from here: with none it drew a new one, and every
                # message of the run's agents was then of another run
                raise JournalError(f"{path}, line {lineno}: a header without a run id")
            header = item
        elif header is None:
            raise JournalError(f"{path}, line {lineno}: the journal does not start with its header")
        elif isinstance(item, Incarnation):
            epochs = max(epochs, item.epoch)
        elif isinstance(item, Sealed):
            sealed = True
        else:
            want = entries[-1].record.tick + 1 if entries else 1
            if item.record.tick != want:
                raise JournalError(f"{path}, line {lineno}: tick {item.record.tick} where tick {want} belongs")
            entries.append(item)
    if header is None:
        raise JournalError(f"{path} holds no journal header (empty, or not a karma-coordinator journal)")
    return Resumed(header, epochs + 1, entries, good, sealed)


class JournalWriter:
    """Appends lines to a journal, each flushed to the operating system before returning."""

    def __init__(self, path: str, truncate_to: int | None = None) -> None:
        if truncate_to is None:
            self._fh = open(path, "wb")
        else:
            self._fh = open(path, "r+b")
            self._fh.truncate(truncate_to)
            self._fh.seek(truncate_to)
        self.path = path

    @classmethod
    def begin(cls, path: str, header: Header) -> JournalWriter:
        """A new journal, its header written."""
        w = cls(path)
        w.write(header)
        return w

    @classmethod
    def take_over(cls, path: str, resumed: Resumed) -> JournalWriter:
        """The journal ``resumed`` was read from, for its next incarnation: a torn last line cut
        off (a line after it would otherwise be glued to it) and the incarnation written."""
        w = cls(path, truncate_to=resumed.good_bytes)
        w.write(Incarnation(resumed.epoch))
        return w

    def write(self, item: Header | Incarnation | Entry | Sealed) -> None:
        """One line, flushed (a killed process loses nothing written; ``fsync`` is left to the OS)."""
        self._fh.write(_encoder.encode(item) + b"\n")
        self._fh.flush()

    def close(self) -> None:
        """Flush to disk and close."""
        try:
            os.fsync(self._fh.fileno())
        except OSError:
            pass
        self._fh.close()
