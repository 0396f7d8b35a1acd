"""Writing a file so that a reader, a crash or a second writer never sees part of one."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside `path` (same suffix, so writers that infer a format from it still do;
    the process id in its name, so writers in two processes never share one) that replaces `path`
    when the block ends without an error, and is removed when it raises."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_with(path: str | Path, write: Callable[[Path], None]) -> None:
    """`write(tmp)`, then rename onto `path`."""
    with atomic_path(path) as tmp:
        write(tmp)
