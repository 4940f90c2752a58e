"""Reading user-named files safely: regular files only, under a size cap, never blocking."""

from __future__ import annotations

import os
import stat
from pathlib import Path

MiB = 1024 * 1024
# A scenario is a few KB of TOML; a recording of paper_dsi is 3.3 MB: 1 GiB is far above any
# recording the fleet writes, and low enough to be read whole on this machine.
SCENARIO_CAP = 1 * MiB
RECORDING_CAP = 1024 * MiB
SHOWN = 120  # characters of a user's value echoed back in an error message


class InputFileError(ValueError):
    """A file given by the user cannot be read as input; the message says why, in one line."""


def short(value: object, limit: int = SHOWN) -> str:
    """repr of a value cut to `limit` characters, so an error never echoes megabytes."""
    text = repr(value) if not isinstance(value, str) else value
    text = text.replace("\n", "\\n")
    if len(text) > limit:
        return f"{text[:limit]}... ({len(text)} characters)"
    return text


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def check_regular(path: str | Path, cap: int, what: str) -> int:
    """The size of `path` if it is a regular file of at most `cap` bytes; else InputFileError.

    stat() never opens the file, so a FIFO or a device cannot block or stream forever.
    """
    name = short(str(path))
    try:
        st = os.stat(path)
    except OSError as e:
        raise InputFileError(f"{name}: cannot read {what}: {e.strerror}") from None
    except ValueError as e:  # an embedded NUL byte in the path
        raise InputFileError(f"{name}: cannot read {what}: {e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputFileError(f"{name}: {what} must be a regular file, this is {_kind(st.st_mode)}")
    if st.st_size > cap:
        raise InputFileError(f"{name}: {what} is {st.st_size} bytes, over the {cap} byte limit")
    return st.st_size


def open_regular(path: str | Path, cap: int, what: str):  # -> BinaryIO
    """Open a checked regular file for reading without blocking (O_NONBLOCK), re-checked after
    opening (the path may have been swapped for a FIFO in between)."""
    check_regular(path, cap, what)
    name = short(str(path))
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise InputFileError(f"{name}: cannot read {what}: {e.strerror}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_size > cap:
        os.close(fd)
        raise InputFileError(f"{name}: {what} changed while being opened")
    return os.fdopen(fd, "rb")


def read_capped(path: str | Path, cap: int, what: str) -> bytes:
    """The bytes of a regular file of at most `cap` bytes (never more are read)."""
    with open_regular(path, cap, what) as fh:
        try:
            data = fh.read(cap + 1)
        except OSError as e:
            raise InputFileError(f"{short(str(path))}: cannot read {what}: {e.strerror}") from None
    if len(data) > cap:
        raise InputFileError(f"{short(str(path))}: {what} grew over the {cap} byte limit")
    return data
