"""Writing a file so that a reader, a crash or a second writer never sees part of one, and so that a
file a user put beside the outputs is never replaced.

A write that the disk refuses (full, read-only, no permission) raises OSError naming the file that was
being written, not the temporary one, so the command line can report it in one line."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path

log = logging.getLogger(__name__)


_TEMPORARY = re.compile(r"\..+\.[0-9]+\.tmp(\.[^.]*)?")


def temporary_name(path: Path) -> str:
    """The name `atomic_path` writes `path` under first: hidden, with the process id (writers in two
    processes never share one) and `path`'s suffix (writers that infer a format from it still do)."""
    return f".{path.stem}.{os.getpid()}.tmp{path.suffix}"


def is_temporary(name: str) -> bool:
    """Whether `name` is an `atomic_path` temporary (of any process), e.g. one a crash left behind."""
    return _TEMPORARY.fullmatch(name) is not None


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside `path` that replaces `path` when the block ends without an error, and is
    removed when it raises."""
    path = Path(path)
    tmp = path.with_name(temporary_name(path))
    try:
        yield tmp
        tmp.replace(path)
    except OSError as err:
        raise OSError(err.errno, err.strerror or str(err), str(path)) from err
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_with(path: str | Path, write: Callable[[Path], None]) -> None:
    """`write(tmp)`, then rename onto `path`."""
    with atomic_path(path) as tmp:
        write(tmp)


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Outputs:
    """A folder that a command writes its results into, which may also hold files it did not write:
    an evaluation folder with the user's own figures, or the folder of a `--record` video.

    A name is written in place when it is free, or when the file there is one this class wrote and
    nobody has changed since (its SHA-256 is in the folder's MANIFEST). Any other file of that name
    is left as it is, and the result goes beside it as `stem.1.suffix` (`.2`, ...), with a warning
    naming both, so a rerun never replaces a user's file and never loses the computed result."""

    MANIFEST = ".hopper-mjx-outputs.json"

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def _manifest(self) -> dict[str, str]:
        try:
            recorded = json.loads((self.folder / self.MANIFEST).read_text())
        except (OSError, ValueError):
            return {}
        return recorded if isinstance(recorded, dict) else {}

    def _ours(self, path: Path, manifest: dict[str, str]) -> bool:
        return manifest.get(path.name) == _digest(path)

    def target(self, name: str) -> Path:
        """Where `name` will be written (see the class docstring)."""
        manifest = self._manifest()
        wanted = self.folder / name
        candidate, n = wanted, 0
        while candidate.exists() and not (candidate.is_file() and self._ours(candidate, manifest)):
            n += 1
            candidate = wanted.with_name(f"{wanted.stem}.{n}{wanted.suffix}")
        if candidate != wanted:
            log.warning("%s was not written by hopper-mjx; left as it is, wrote %s", wanted, candidate)
        return candidate

    def write(self, name: str, write: Callable[[Path], None]) -> Path:
        """`write(tmp)` atomically to `target(name)`, recorded as ours; returns the path written."""
        path = self.target(name)
        self.folder.mkdir(parents=True, exist_ok=True)
        write_with(path, write)
        manifest = self._manifest()
        manifest[path.name] = _digest(path)
        write_text(self.folder / self.MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        return path

    def write_text(self, name: str, text: str) -> Path:
        return self.write(name, lambda tmp: tmp.write_text(text))
