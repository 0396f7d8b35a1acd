"""Traced programs kept on disk, so that a warm start skips Python's tracing as well as XLA's compile.

JAX's persistent compilation cache (`cli.prepare_jax`) keeps compiled executables, keyed by the
lowered program: to find its key, a process must first trace its Python again, which for an ARS
iteration of MJX's step takes 6-12 s of a 2-core machine's start. `stored` keeps the lowered program
itself (`jax.export`: StableHLO) in `traced/` beside that cache, keyed by everything it was traced
from: this package's source and model file, the versions of the libraries that trace it, JAX's
settings, the caller's description of what the function computes (its config), the arguments'
structure, shapes, types and shardings, and the device mesh. A process that finds it reads it in
milliseconds, and XLA's cache then holds its executable. The first process runs the stored program
too, so a warm run computes exactly what the cold one did.

A key that changes only costs a new trace; nothing is ever looked up by less than all of the above.
`rm -r` the cache folder (README, Training speed) clears both stores.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hopper_mjx import files
from hopper_mjx.env import MODEL_PATH

STORE_VERSION = 1
"""Part of every key: raise it when the file format below changes."""

LIBRARIES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy")
"""The distributions whose code runs while a program is traced."""


def folder() -> Path | None:
    """`traced/` in JAX's compilation cache folder; None when no such cache is set (then nothing is
    stored: tests and scripts trace as plain `jax.jit` does) or in a multi-process run, whose
    programs span devices that one process cannot address."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache) / "traced" if cache and jax.process_count() == 1 else None


@functools.cache
def _code_fingerprint() -> bytes:
    digest = hashlib.sha256()
    package = Path(__file__).resolve().parent
    for path in sorted(package.rglob("*.py")):
        digest.update(str(path.relative_to(package)).encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(MODEL_PATH.read_bytes())
    for name in LIBRARIES:
        digest.update(f"{name}=={importlib.metadata.version(name)}\0".encode())
    return digest.digest()


def key(name: str, description: str, args: tuple[Any, ...], mesh: Mesh) -> str:
    """The store's key for `name` traced for `args` on `mesh` under `description` (see the module
    docstring)."""
    leaves, tree = jax.tree.flatten(args)
    digest = hashlib.sha256(_code_fingerprint())
    settings = sorted((k, repr(v)) for k, v in jax.config.values.items())
    shapes = [(jax.numpy.shape(x), str(jax.numpy.result_type(x)), _sharding(x)) for x in leaves]
    for part in (STORE_VERSION, name, description, tree, settings, shapes, mesh, jax.devices()):
        digest.update(repr(part).encode() + b"\0")
    return digest.hexdigest()[:32]


def _sharding(x: Any) -> NamedSharding | None:
    sharding = getattr(x, "sharding", None)
    return sharding if isinstance(sharding, NamedSharding) else None


def entry(name: str, *args: Any, description: str, mesh: Mesh, store: Path) -> Path:
    """The file in `store` that holds (or will hold) `stored`'s program for these arguments."""
    return store / f"{name}-{key(name, description, args, mesh)}.bin"


def stored(
    function: Callable[..., Any], name: str, *args: Any, description: str, mesh: Mesh, store: Path | None
) -> Callable[..., Any]:
    """The jitted `function` for arguments like `args`, as a jitted program named `name` on `mesh`'s
    devices, read from (or first written to) `store`; with `store` None, `function` itself.
    `description` must name everything the function's result depends on besides this package's code
    and its arguments (for the ARS iteration: the config's env, conditions, ARS and policy sections).
    Call it with arguments of `args`' structure, shapes and types only; those not placed on the mesh
    are copied to each of its devices, as `jax.jit` places host inputs."""
    if store is None:
        return function
    path = entry(name, *args, description=description, mesh=mesh, store=store)
    if path not in _LOADED:
        _LOADED[path] = _load(function, name, path, args, mesh)
    return _LOADED[path]


@dataclasses.dataclass(frozen=True)
class StoredProgram:
    """A stored program as its function is called: on the arguments' pytrees, `lower` included."""

    jitted: Any
    out_tree: Any

    def __call__(self, *args: Any) -> Any:
        return jax.tree.unflatten(self.out_tree, self.jitted(*jax.tree.leaves(args)))

    def lower(self, *args: Any) -> Any:
        return self.jitted.lower(*jax.tree.leaves(args))


_LOADED: dict[Path, StoredProgram] = {}
"""The programs this process has read or written, by entry: the runs of a sweep, or a resumed run,
share one jitted program and so its executable, as they share `train.build`'s."""


def _load(
    function: Callable[..., Any], name: str, path: Path, args: tuple[Any, ...], mesh: Mesh
) -> StoredProgram:
    try:
        out_tree, serialized = pickle.loads(path.read_bytes())
        exported = jax.export.deserialize(bytearray(serialized))
    except Exception:  # absent, damaged, or not readable by this code: trace again
        exported, out_tree = _export(function, args, mesh)
        path.parent.mkdir(parents=True, exist_ok=True)
        # Whole or not at all: processes that start side by side may write the same entry.
        with files.atomic_path(path) as partial:
            partial.write_bytes(pickle.dumps((out_tree, exported.serialize())))

    def program(*leaves: Any) -> Any:
        return exported.call(*leaves)

    program.__name__ = program.__qualname__ = name  # names XLA's cache entry
    return StoredProgram(jax.jit(program, in_shardings=exported.in_shardings_jax(mesh)), out_tree)


def _export(
    function: Callable[..., Any], args: tuple[Any, ...], mesh: Mesh
) -> tuple[jax.export.Exported, Any]:
    """`function` lowered for `args` on their flat leaves (those not on the mesh replicated over it),
    and the tree of its result."""
    leaves, in_tree = jax.tree.flatten(args)
    out_trees = []

    def flat(*xs: Any) -> list[Any]:
        out, out_tree = jax.tree.flatten(function(*jax.tree.unflatten(in_tree, xs)))
        out_trees.append(out_tree)
        return out

    placed = [_sharding(x) or NamedSharding(mesh, PartitionSpec()) for x in leaves]
    exported = jax.export.export(jax.jit(flat, in_shardings=placed))(*leaves)
    return exported, out_trees[0]
