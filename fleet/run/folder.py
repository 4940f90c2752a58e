"""A run folder belongs to one run: refused when it already holds files, locked while in use.

`claim` makes (or takes) an empty folder and holds an exclusive lock on `DIR/.fleet.lock` for
as long as the run lives (the kernel drops it when the process dies, even by SIGKILL), so two
fleets can never write into one folder, and a new run never mixes with an old run's logs. With
`force`, the old contents are moved (never deleted) to a sibling `DIR.replaced-<time>/`, and
the move is reported.
"""

from __future__ import annotations

import fcntl
import os
import time
from dataclasses import dataclass
from pathlib import Path

from recordings.files import short

LOCK = ".fleet.lock"


class FolderError(Exception):
    """The run folder cannot be used; one line, exit code 2."""


@dataclass
class RunFolder:
    """A folder this process holds the lock of."""

    path: Path
    fd: int
    moved_to: Path | None = None  # where --force moved the previous contents

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)  # closing the descriptor drops the lock
            self.fd = -1


def _holder(fd: int) -> str:
    try:
        pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
    except OSError:
        pid = ""
    return f" (pid {pid})" if pid.isdigit() else ""


def lock(path: Path, what: str = "run folder") -> RunFolder:
    """Lock an existing folder; FolderError if another fleet holds it or it is unusable."""
    name = short(str(path))
    if not path.exists():
        raise FolderError(f"{what} {name} does not exist")
    if not path.is_dir():
        raise FolderError(f"{what} {name} is a file, not a folder")
    try:
        fd = os.open(path / LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as e:
        raise FolderError(f"{what} {name}: cannot write there: {e.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = _holder(fd)
        os.close(fd)
        raise FolderError(f"{what} {name} is in use by another running fleet{holder}; wait "
                          "for it to end or choose another folder") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except OSError:
        pass  # the lock holds without the pid note (a full disk, say)
    return RunFolder(path, fd)


def claim(path: Path, *, force: bool = False, what: str = "--out") -> RunFolder:
    """Create or take `path` for a new run: it must be empty (or `force` moves its contents
    aside) and nobody else may be using it."""
    name = short(str(path))
    if path.exists() and not path.is_dir():
        raise FolderError(f"{what} {name} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FolderError(f"{what} {name}: cannot create the run folder: {e.strerror}") \
            from None
    folder = lock(path, what)
    try:
        entries = sorted(e for e in os.listdir(path) if e != LOCK)
        if entries and not force:
            shown = ", ".join(short(e, 40) for e in entries[:4])
            more = f" and {len(entries) - 4} more" if len(entries) > 4 else ""
            raise FolderError(f"{what} {name} is not empty ({shown}{more}): a run folder holds "
                              "one run; choose a new folder, or pass --force to move its "
                              f"contents to {short(str(path))}.replaced-<time>/")
        if entries:
            folder.moved_to = _move_aside(path, entries)
    except BaseException:
        folder.release()
        raise
    return folder


def _aside(path: Path) -> Path:
    base = path.parent / f"{path.name}.replaced-{time.strftime('%Y%m%d-%H%M%S')}"
    candidate, k = base, 2
    while candidate.exists():
        candidate, k = base.with_name(f"{base.name}-{k}"), k + 1
    return candidate


def _move_aside(path: Path, entries: list[str]) -> Path:
    """Move (rename, same file system) every entry of `path` into a new sibling folder."""
    target = _aside(path)
    try:
        target.mkdir()
        for e in entries:
            os.rename(path / e, target / e)
    except OSError as e:
        raise FolderError(f"--force: cannot move the contents of {short(str(path))} to "
                          f"{short(str(target))}: {e.strerror}") from None
    return target


def unique_default(base: Path) -> Path:
    """`base`, or `base-2`, `base-3`, ... : the first that does not exist yet."""
    candidate, k = base, 2
    while candidate.exists():
        candidate, k = base.with_name(f"{base.name}-{k}"), k + 1
    return candidate
