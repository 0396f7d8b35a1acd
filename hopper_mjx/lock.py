"""One writer per run folder: a lock file that names its holder and frees itself when the holder dies.

The holder keeps `fcntl.flock` on the file for as long as it writes, and the file holds its pid, host
and start time for the message a second writer sees. The kernel drops the flock when the holding
process exits for any reason (SIGKILL and a crash included), so a lock left by a dead run is found
stale by the next writer, which takes it over with a warning; a lock never needs deleting by hand.
A file lock on a network filesystem is only as good as that filesystem's lock support (NFSv4 and
Lustre with `flock` mounts have it).

Within one process the lock is re-entrant: `hopper-mjx train --overwrite` holds it while it deletes
the old run and while `train` (which takes it too) writes the new one.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

log = logging.getLogger(__name__)

_held: dict[Path, tuple[int, int]] = {}
"""Locks this process holds: path -> (file descriptor, how many times taken)."""


class LockedError(Exception):
    """The folder is being written by another process; the message names it (the command line
    reports it in one line, exit code 2)."""


def _holder(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    try:
        held = json.loads(os.read(fd, 4096) or b"{}")
    except ValueError:
        held = {}
    if not isinstance(held, dict) or "pid" not in held:
        return "another process"
    return f"pid {held['pid']} on {held.get('host', '?')} (since {held.get('since', '?')})"


def _flock(fd: int, tries: int) -> bool:
    """Whether the flock was taken, trying `tries` times 20 ms apart (a `check_free` probe holds the lock
    for a moment)."""
    for attempt in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if attempt + 1 < tries:
                time.sleep(0.02)
    return False


def check_free(path: str | Path) -> None:
    """LockedError naming the holder if a live process other than this one holds the lock file
    `path`; writes nothing, so a command can say that a folder is taken before it writes anything."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return
    try:
        if path.resolve() not in _held and not _flock(fd, 1):
            raise LockedError(_held_message(path, fd))
    finally:
        os.close(fd)


def _held_message(path: Path, fd: int) -> str:
    return f"{path.parent} is being written by {_holder(fd)}; lock file {path}"


def _open_locked(path: Path) -> int:
    """A descriptor of `path` under our flock; the file the path names when the lock was taken (a
    holder that releases unlinks the file, so a lock on an unlinked file is tried again)."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if not _flock(fd, 10):
            message = _held_message(path, fd)
            os.close(fd)
            raise LockedError(message)
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextlib.contextmanager
def hold(path: str | Path) -> Iterator[None]:
    """Hold the lock file `path` for the block (its folder must exist); LockedError if a live process
    holds it."""
    path = Path(path).resolve()
    if path in _held:
        fd, count = _held[path]
        _held[path] = (fd, count + 1)
    else:
        fd = _open_locked(path)
        if os.fstat(fd).st_size:
            log.warning("%s: taking over the lock of %s, which no longer runs", path.parent, _holder(fd))
        since = time.strftime("%Y-%m-%d %H:%M:%S")
        record = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": since}) + "\n"
        os.ftruncate(fd, 0)
        os.pwrite(fd, record.encode(), 0)
        _held[path] = (fd, 1)
    try:
        yield
    finally:
        fd, count = _held[path]
        if count > 1:
            _held[path] = (fd, count - 1)
        else:
            del _held[path]
            with contextlib.suppress(OSError):
                path.unlink()
            os.close(fd)
