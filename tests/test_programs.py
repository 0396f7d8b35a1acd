"""The program store: a traced program read back from disk computes what the function does, without
tracing it, and any change to what it was traced from is a different entry."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import NamedSharding, PartitionSpec

from hopper_mjx import programs
from hopper_mjx.rollout import device_mesh


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class Pair:
    left: jax.Array
    right: jax.Array


def _args(on_mesh: bool = True) -> tuple[Pair, np.ndarray]:
    """A dataclass, one of its arrays sharded over both devices (or not placed at all), and a host
    array, as the iteration and the evaluation take them."""
    left = jnp.arange(8.0)
    if on_mesh:
        left = jax.device_put(left, NamedSharding(device_mesh(), PartitionSpec("batch")))
    return Pair(left, jnp.ones((8, 3), jnp.int32)), np.linspace(0.0, 1.0, 8, dtype=np.float32)


def _stored(function, args: tuple, store: Path | None):
    return programs.stored(function, "f", *args, description="description", mesh=device_mesh(), store=store)


def _traced_once(traces: list[int]):
    @jax.jit
    def function(pair: Pair, scale: np.ndarray) -> dict[str, jax.Array | Pair]:
        """A program over both devices, whatever its inputs' placement (as the evaluation's)."""
        traces.append(1)
        scale = jax.lax.with_sharding_constraint(scale, NamedSharding(device_mesh(), PartitionSpec("batch")))
        return {"sum": jnp.sum(pair.left * scale), "pair": Pair(pair.right.T, jnp.cumsum(pair.left))}

    return function


@pytest.mark.parametrize("on_mesh", [True, False])
def test_a_stored_program_is_read_back_without_tracing_and_computes_the_same(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, on_mesh: bool
) -> None:
    """Also within one process: the second lookup of an entry returns the program of the first."""
    args = _args(on_mesh)
    traces: list[int] = []
    function = _traced_once(traces)
    expected = jax.device_get(function(*args))
    assert traces == [1]

    first = _stored(function, args, tmp_path)
    assert [p.name.split("-")[0] for p in tmp_path.iterdir()] == ["f"]

    @jax.jit
    def never(*_):
        raise AssertionError("a stored program must not trace its function")

    assert _stored(never, args, tmp_path) is first
    monkeypatch.setattr(programs, "_LOADED", {})  # as a new process: read from the file
    second = _stored(never, args, tmp_path)
    for program in (first, second):
        out = jax.device_get(program(*args))
        assert jax.tree.structure(out) == jax.tree.structure(expected)
        for got, want in zip(jax.tree.leaves(out), jax.tree.leaves(expected), strict=True):
            np.testing.assert_array_equal(got, want)


def test_without_a_store_the_function_is_used_as_it_is() -> None:
    function = _traced_once([])
    assert _stored(function, _args(), None) is function


def test_every_change_of_what_a_program_is_traced_from_is_another_key() -> None:
    pair, scale = _args()
    mesh = device_mesh()
    base = programs.key("f", "description", (pair, scale), mesh)
    assert programs.key("f", "description", _args(), mesh) == base, "equal inputs, equal key"
    changed = [
        programs.key("g", "description", (pair, scale), mesh),
        programs.key("f", "another description", (pair, scale), mesh),
        programs.key("f", "description", (pair, scale[:4]), mesh),
        programs.key("f", "description", (pair, scale.astype(np.int32)), mesh),
        programs.key("f", "description", (dataclasses.replace(pair, left=jnp.arange(8.0)), scale), mesh),
        programs.key("f", "description", (scale, pair), mesh),
        programs.key("f", "description", (pair, scale), device_mesh(1)),
    ]
    assert len({base, *changed}) == 1 + len(changed)


@pytest.mark.parametrize("damage", [b"", b"not a stored program"])
def test_a_damaged_entry_is_traced_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, damage: bytes
) -> None:
    args = _args()
    function = _traced_once([])
    _stored(function, args, tmp_path)
    (entry,) = tmp_path.iterdir()
    entry.write_bytes(damage)
    monkeypatch.setattr(programs, "_LOADED", {})
    program = _stored(function, args, tmp_path)
    np.testing.assert_array_equal(program(*args)["sum"], function(*args)["sum"])
    assert entry.stat().st_size > len(damage), "the entry is written again"
