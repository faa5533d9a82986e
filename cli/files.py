"""Reading the files a user names (scenarios, experiments, maps): regular files only, of a
bounded size, as UTF-8 text, with one clear error for anything else."""

from __future__ import annotations

import os
import stat
import tempfile

#: The largest input file read (a map of 1000 x 1000 cells is about 1 MB).
MAX_BYTES = 4 * 1024 * 1024


class InputFileError(ValueError):
    """A named file that cannot be used as input, with the reason."""


def read_text(path: str | os.PathLike, what: str, limit: int = MAX_BYTES) -> str:
    """The text of a regular file of at most ``limit`` bytes (never a device, pipe or folder:
    reading those could hang or exhaust memory)."""
    try:
        with open(path, "rb", opener=lambda p, flags: os.open(p, flags | os.O_NONBLOCK)) as fh:
            info = os.fstat(fh.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise InputFileError(f"{what} {path} is not a regular file")
            if info.st_size > limit:
                raise InputFileError(f"{what} {path} is {info.st_size} bytes; at most {limit} are read")
            data = fh.read(limit + 1)
    except OSError as exc:
        raise InputFileError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise InputFileError(f"{what} {path} is larger than {limit} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputFileError(f"{what} {path} is not UTF-8 text") from None


def check_writable(path: str | os.PathLike, what: str) -> None:
    """Raise InputFileError unless ``path`` can be written (checked before a run, so that a long
    run never fails at its end for want of a place to put its result)."""
    try:
        if os.path.exists(path):
            if not os.path.isfile(path):  # a pipe or device could block the run forever
                raise InputFileError(f"cannot write {what} {path}: it is not a regular file")
            with open(path, "a", encoding="utf-8"):  # appends nothing
                pass
        else:
            # a scratch file beside it, never the path itself: a file that appeared and vanished
            # again would mislead whoever watches for it (a supervisor, a test waiting for a journal)
            fd, scratch = tempfile.mkstemp(dir=os.path.dirname(os.fspath(path)) or ".",
                                           prefix=".karma-write-check-")
            os.close(fd)
            os.unlink(scratch)
    except OSError as exc:
        raise InputFileError(f"cannot write {what} {path}: {exc.strerror or exc}") from None


def map_spec(value: str, base: str | os.PathLike | None = None) -> str:
    """What a configuration's ``map`` holds for a user's ``--map``/``map =``: '' or a built-in
    name as given, a map file (relative to ``base``) as its text, checked, so that a bad map is
    one line naming the problem; text already read passes through."""
    from karma_dmapf.engine.maps import BUILTIN, MapError, parse

    if not value or value in BUILTIN:
        return value
    if "\n" in value:
        text, name = value, "map"
    else:
        path = os.path.join(base, value) if base is not None and not os.path.isabs(value) else value
        if not os.path.exists(path):
            raise InputFileError(f"map {value!r} is neither a built-in map ({', '.join(BUILTIN)}) nor a file")
        text, name = read_text(path, "map file"), str(path)
    try:
        parse(text, name)
    except MapError as exc:
        raise InputFileError(str(exc)) from None
    return text
