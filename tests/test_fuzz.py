"""Bad input fuzzing: generated config and sweep files either run or are rejected in one line, exit code 2.

Every document is fed to the command line's `--dry-run` (`train --config` and `sweep`). The promise:
the return code is 0 or 2, never an escaping exception; on 2, stderr is exactly one line
`hopper-mjx: config error: <key path>: ...` naming a key of the schema or of the document (`config:`,
`sweep...` for the file as a whole); on 0 the printed result matches what the library reads; and the
`--out` folder, or anything else, is never created. A config accepted there must also be runnable: its
environment and ARS build, and every count it implies fits JAX's 32-bit arithmetic.

The documents start from valid configs and sweeps and are mutated: keys dropped, unknown keys added
(also nested, also empty or unprintable), values replaced by ones of the wrong type, out of range, at
the edges of int32 / float32, NaN and Infinity (Python's json reads and writes them), wrong nesting;
and whole files broken: not an object, not JSON, not UTF-8, empty, nested thousands deep, an integer of
5000 digits. The `@example`s are the inputs that failed before the fixes in hopper_mjx/config.py and
hopper_mjx/sweep.py. Hypothesis runs derandomized, so every run tries the same examples.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import io
import itertools
import json
import math
import tempfile
import types
import typing
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest
from conftest import TINY as TINY_RUN
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from hopper_mjx import cli
from hopper_mjx.ars import ARS
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import (
    INT32_MAX,
    MAX_DEVICES,
    MAX_DIRECTIONS,
    MAX_EVAL_EPISODES,
    SEED_MAX,
    ConfigError,
    TrainConfig,
    from_dict,
    load,
    to_dict,
)
from hopper_mjx.env import HopperEnv
from hopper_mjx.rollout import device_mesh, stepped_batch
from hopper_mjx.sweep import NAME_MAX, plan
from hopper_mjx.train import build

ROOT = Path(__file__).resolve().parent.parent
QUICK = json.loads((ROOT / "experiments" / "configs" / "quick.json").read_text())
PAPER = json.loads((ROOT / "experiments" / "configs" / "paper.json").read_text())
SWEEP = json.loads((ROOT / "experiments" / "sweeps" / "step_noise_directions.json").read_text())
TINY = to_dict(TINY_RUN)  # a full config object: the reference run of the suite
BASES = (QUICK, TINY, PAPER, {}, to_dict(TrainConfig()))
PREFIX = "hopper-mjx: config error: "

FUZZ = settings(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)


def examples(name: str, cases: list) -> Any:
    """`@example(name=case)` for every case, tried in order before the generated ones."""

    def decorate(test):
        for case in reversed(cases):
            test = example(**{name: case})(test)
        return test

    return decorate


def _schema(cls: type, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    """Every key path of the config (nested objects included) and its type hint."""
    paths = {}
    for name, hint in typing.get_type_hints(cls).items():
        paths[(*prefix, name)] = hint
        if dataclasses.is_dataclass(hint):
            paths.update(_schema(hint, (*prefix, name)))
    return paths


SCHEMA = _schema(TrainConfig)
LEAVES = sorted(p for p, hint in SCHEMA.items() if not dataclasses.is_dataclass(hint))
SCHEMA_KEYS = {".".join(p) for p in SCHEMA}

# Values that are in range, or near it, for each key: mutations with these give accepted configs too.
_PLAUSIBLE = {
    "seed": st.integers(0, 2**32 - 1),
    "iterations": st.integers(1, 1000),
    "evaluation.episodes": st.integers(1, 64),
    "runtime.num_devices": st.sampled_from([1, 2, 3, "all"]),
    "env.control_frequency_hz": st.sampled_from([1000.0, 500, 250.0, 100.0, 300.0, 2000.0, 1.0, 0.01]),
    "env.horizon_steps": st.integers(1, 30000),
    "env.task.name": st.sampled_from(["stand", "hop", "jump"]),
    "env.leg_tilt_limit_deg": st.floats(0.0, 90.0),
    "env.frame_tilt_limit_deg": st.floats(0.0, 90.0),
    "env.start_tilt_deg": st.floats(0.0, 90.0),
    "env.action_limit": st.floats(0.0, 0.1),
    "env.rest_length_max": st.none() | st.floats(0.0, 1.0),
    "env.max_speed": st.floats(0.0, 1000.0),
    "ars.num_directions": st.integers(1, 64),
    "ars.top_directions": st.integers(1, 64),
    "ars.directions_per_condition": st.sampled_from([1, 2, 4, 8, 3, 64]),
    "policy.action_scale": st.floats(0.0, 1e-3),
    "runtime.chunk_control_steps": st.integers(1, 200),
}


def _plausible_for_hint(hint: Any) -> st.SearchStrategy:
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    by_type = {
        type(None): st.none(),
        bool: st.booleans(),
        int: st.integers(1, 100),
        float: st.floats(0.0, 2.0),
        str: st.sampled_from(["all", "sgd", "adam"]),
    }
    strategies = [
        st.tuples(*(_plausible_for_hint(t) for t in typing.get_args(o))).map(lambda v: sorted(v))
        if typing.get_origin(o) is tuple
        else by_type[o]
        for o in options
    ]
    return st.one_of(strategies)


PLAUSIBLE = {
    p: _PLAUSIBLE[".".join(p)] if ".".join(p) in _PLAUSIBLE else _plausible_for_hint(SCHEMA[p])
    for p in LEAVES
}

EDGE_INTS = [0, -1, 1, 2, 3, 65536, 65537, 2**31 - 1, 2**31, 2**32 - 2, 2**32 - 1, 2**32, 2**53 + 1]
EDGE_INTS += [2**63 - 1, 2**63, 10**30, -(10**30), 10**400]
EDGE_FLOATS = [0.0, -0.0, -1.0, 5e-324, 1e-45, 1e-39, 1.2e-38, 3.4e38, 3.5e38, 1e300, -1e300]
EDGE_FLOATS += [math.nan, math.inf, -math.inf, 89.999, 90.0, 300.0, 1e-300]
EDGE = st.sampled_from(EDGE_INTS + EDGE_FLOATS)
FIELD_NAMES = sorted({p[-1] for p in SCHEMA})
KEYS = st.sampled_from([*FIELD_NAMES, "", "a.b", "a\nb", "\x00", "x", "é"]) | st.text(max_size=4)
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 70000),
    EDGE,
    st.floats(),
    st.text(max_size=6),
    st.sampled_from(["all", "sgd", "adam", "", "some", "1", "1e3"]),
)
WEIRD = st.recursive(
    SCALARS, lambda c: st.lists(c, max_size=3) | st.dictionaries(KEYS, c, max_size=3), max_leaves=5
)


def _dict_paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Key paths of a document, through nested objects."""
    if not isinstance(doc, dict):
        return []
    out = []
    for key, value in doc.items():
        out.append((*prefix, key))
        out += _dict_paths(value, (*prefix, key))
    return out


def _put(doc: dict, path: tuple, value: Any) -> None:
    node = doc
    for part in path[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[path[-1]] = value


def _parent(doc: dict, path: tuple) -> dict:
    node = doc
    for part in path[:-1]:
        node = node[part]
    return node


@st.composite
def config_docs(draw, bases=BASES, max_ops: int = 3) -> dict:
    """A valid config dict, mutated up to `max_ops` times."""
    doc = copy.deepcopy(draw(st.sampled_from(bases)))
    for _ in range(draw(st.integers(0, max_ops))):
        op = draw(st.sampled_from(["plausible", "plausible", "edge", "weird", "drop", "unknown", "wrap"]))
        existing = _dict_paths(doc)
        if op == "plausible":
            path = draw(st.sampled_from(LEAVES))
            _put(doc, path, draw(PLAUSIBLE[path]))
        elif op == "edge":
            _put(doc, draw(st.sampled_from(LEAVES)), draw(EDGE))
        elif op == "weird":
            _put(doc, draw(st.sampled_from(sorted(SCHEMA))), draw(WEIRD))
        elif op == "unknown":
            where = draw(st.sampled_from([(), ("env",), ("ars",), *(p for p in existing if p in SCHEMA)]))
            _put(doc, (*where, draw(KEYS)), draw(SCALARS))
        elif existing:
            path = draw(st.sampled_from(existing))
            parent = _parent(doc, path)
            if op == "drop":
                del parent[path[-1]]
            else:
                value = parent[path[-1]]
                parent[path[-1]] = draw(st.sampled_from([[value], {"value": value}, {path[-1]: value}]))
    return doc


@st.composite
def json_files(draw, docs: st.SearchStrategy, json_share: int = 8) -> bytes:
    """A document from `docs` as a file's bytes: JSON (`json_share` in `json_share` + 10), or broken as a
    whole in one of 10 ways."""
    doc = draw(docs)
    text = json.dumps(doc)  # NaN and Infinity as Python's json writes them
    form = draw(
        st.sampled_from(
            ["json"] * json_share
            + [
                "top",
                "truncated",
                "inserted",
                "latin1",
                "bad_byte",
                "utf16",
                "bom",
                "empty",
                "deep",
                "digits",
            ]
        )
    )
    if form == "top":  # anything but an object at the top
        return json.dumps(draw(st.one_of(SCALARS, st.lists(WEIRD, max_size=3), st.just([doc])))).encode()
    if form == "truncated":
        return text[: draw(st.integers(0, len(text) - 1))].encode()
    if form == "inserted":
        at = draw(st.integers(0, len(text)))
        return (text[:at] + draw(st.text(min_size=1, max_size=3)) + text[at:]).encode(
            "utf-8", "surrogatepass"
        )
    if form == "latin1":
        return json.dumps({"é": 1, **doc}, ensure_ascii=False).encode("latin-1", "replace")
    if form == "bad_byte":
        at = draw(st.integers(0, len(text)))
        return text[:at].encode() + bytes([draw(st.integers(0x80, 0xFF))]) + text[at:].encode()
    if form == "utf16":
        return text.encode("utf-16")
    if form == "bom":
        return b"\xef\xbb\xbf" + text.encode()
    if form == "empty":
        return draw(st.sampled_from([b"", b" ", b"\n", b"\x00"]))
    if form == "deep":  # nested past the limit, past Python's recursion limit, or past both by far
        depth = draw(st.sampled_from([33, 500, 5000, 100_000]))
        nested = "[" * depth + "]" * depth
        return draw(
            st.sampled_from([nested, f'{{"env": {nested}}}', f'{{"ars": {{"x": {nested}}}}}'])
        ).encode()
    if form == "digits":  # longer than Python's int parsing allows (4300 digits), and just below
        digits = draw(st.sampled_from([4000, 5000]))
        return f'{{"seed": 1{"0" * digits}}}'.encode()
    return text.encode()


def _main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def _shown(key: Any) -> str:
    """A key as the error messages name it: itself, or a JSON string when empty or unprintable."""
    return key if key and key.isprintable() else json.dumps(key)


def _assert_one_line_error(stdout: str, stderr: str) -> str:
    assert stdout == ""
    assert stderr.startswith(PREFIX) and stderr.endswith("\n") and stderr.count("\n") == 1, stderr
    message = stderr[len(PREFIX) : -1]
    assert message.isprintable(), message  # document text is quoted with repr() or json.dumps()
    return message


def _listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@functools.cache
def _env(params) -> HopperEnv:
    return HopperEnv(params)


@functools.cache
def _ars(env_params, ars_cfg, policy_cfg, chunk_control_steps: int, num_devices: int) -> ARS:
    mesh = device_mesh(num_devices)
    return ARS(_env(env_params), ars_cfg, mesh, policy=policy_cfg, chunk_control_steps=chunk_control_steps)


def assert_runnable(cfg: TrainConfig) -> None:
    """What training does with an accepted config later works: the environment and ARS build, the seed
    gives distinct 32-bit keys, floats survive float32, and the int32 counters and step sums do not
    overflow for any device count the config allows."""
    env = _env(cfg.env)
    runtime = cfg.runtime
    devices = min(2, len(jax.devices())) if runtime.num_devices == "all" else 1
    ars = _ars(cfg.env, cfg.ars, cfg.policy, runtime.chunk_control_steps, devices)
    for seed in (cfg.seed, cfg.seed + 1):  # training and evaluation keys
        assert np.asarray(jax.random.PRNGKey(seed)).tolist() == [0, seed]
    for path, value in _leaf_values(to_dict(cfg)):
        if isinstance(value, float):  # a normal float32: XLA on the CPU reads subnormals as zero
            assert value == 0 or np.finfo(np.float32).tiny <= abs(value) <= np.finfo(np.float32).max, path
    n = cfg.ars.num_directions
    assert n <= MAX_DIRECTIONS and cfg.evaluation.episodes <= MAX_EVAL_EPISODES
    assert runtime.num_devices == "all" or runtime.num_devices <= MAX_DEVICES
    assert cfg.iterations * 2 * n <= INT32_MAX  # ARSState.episodes
    assert cfg.env.horizon_steps <= INT32_MAX  # State.steps < horizon_steps
    assert env.action_repeat <= cfg.env.horizon_steps
    steps = -(-cfg.env.horizon_steps // env.action_repeat)  # whole control steps, then whole chunks
    steps = -(-steps // runtime.chunk_control_steps) * runtime.chunk_control_steps
    assert steps == ars.max_control_steps
    for devices in (1, 2, 3, MAX_DEVICES) if runtime.num_devices == "all" else (runtime.num_devices,):
        assert steps * env.action_repeat * stepped_batch(2 * n, devices) <= INT32_MAX  # sim_steps_computed
    assert int(ars.init(cfg.seed).episodes) == 0


def _leaf_values(doc: dict, prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for key, value in doc.items():
        if isinstance(value, dict):
            out += _leaf_values(value, f"{prefix}{key}.")
        else:
            out.append((prefix + key, value))
    return out


@pytest.fixture(scope="module", autouse=True)
def _two_devices():
    """Start JAX's backend with conftest's 2 devices before the CLI would set its own count."""
    assert len(jax.devices()) == 2


# ---------------------------------------------------------------------------------------------------
# Config files


CONFIG_REGRESSIONS = [
    # Non-UTF-8 file: Path.read_text raised UnicodeDecodeError, a traceback.
    b'{"seed": 1, "\xff": 2}',
    # An integer of more digits than Python parses: json.loads raised ValueError, a traceback.
    b'{"seed": 1' + b"0" * 5000 + b"}",
    # Nested deeper than the recursion limit: json.loads raised RecursionError.
    b"[" * 100_000 + b"]" * 100_000,
    # A huge int for an int env field: EnvParams.validate's float() raised OverflowError.
    b'{"env": {"horizon_steps": 1' + b"0" * 400 + b"}}",
    # ... and for a float field: math.isfinite() raised OverflowError.
    b'{"env": {"drop_height": 1' + b"0" * 400 + b"}}",
    # Control rates so low that env.control_period_steps divides by zero or rounds infinity.
    b'{"env": {"control_frequency_hz": 5e-324}}',  # ZeroDivisionError
    b'{"env": {"control_frequency_hz": 1e-306}}',  # OverflowError
    # A newline in an unknown key printed a two-line error.
    b'{"a\\nb": 1}',
    b'{"env": {"\\n": 1}}',
    # Accepted before, but would fail or overflow once training starts:
    b'{"seed": 4294967296}',  # PRNGKey keeps 32 bits: the same key as seed 0
    b'{"seed": 9223372036854775808}',  # PRNGKey raises OverflowError
    b'{"env": {"horizon_steps": 2147483648}}',  # State.steps < horizon fails to trace in int32
    b'{"iterations": 40000000, "ars": {"num_directions": 32}}',  # episodes counter wraps around
    b'{"ars": {"num_directions": 65536, "top_directions": 1}, "env": {"horizon_steps": 20000}}',
    b'{"ars": {"num_directions": 1000000000, "top_directions": 1}}',  # absurd memory
    b'{"evaluation": {"episodes": 1000000000}}',
    b'{"runtime": {"chunk_control_steps": 2147483647}}',  # a chunk runs to its end: forever
    b'{"env": {"control_frequency_hz": 0.01}}',  # a 100000-step control period, longer than the episode
    b'{"env": {"control_frequency_hz": 1e-300}}',  # a period of 1e303 steps: lax.scan cannot run it
    # (Rejected here only because JAX already runs: in a fresh process the CLI asked XLA for that many
    # CPU devices, minutes and gigabytes.)
    b'{"runtime": {"num_devices": 100000}}',
    b'{"env": {"drop_height": 1e300}}',  # inf in float32
    b'{"ars": {"step_size": 1e-40}}',  # a float32 subnormal: `> 0` is False in a jitted function
]


def _check_config_file(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path, out = folder / "c.json", folder / "run"
        path.write_bytes(data)
        code, stdout, stderr = _main(["train", "--config", str(path), "--out", str(out), "--dry-run"])
        assert _listing(folder) == {"c.json"}, "the dry run wrote something"
        assert code in (0, 2), (code, stderr)
        if code == 2:
            message = _assert_one_line_error(stdout, stderr)
            event(f"rejected: {message.split(':')[0][:20]}")
            try:
                doc = json.loads(data)
            except (ValueError, RecursionError):
                doc = None
            named = {"config"} | SCHEMA_KEYS | {".".join(map(_shown, p)) for p in _dict_paths(doc)}
            assert any(message.startswith(key + ": ") for key in named), message
            return
        assert stderr == ""
        event("accepted")
        printed = json.loads(stdout)
        cfg = load(path)
        assert from_dict(printed) == cfg and printed == to_dict(cfg)
        assert_runnable(cfg)


@settings(FUZZ, max_examples=600)
@given(data=json_files(config_docs()))
@examples("data", CONFIG_REGRESSIONS)
def test_generated_configs_run_or_fail_in_one_line(data):
    _check_config_file(data)


# ---------------------------------------------------------------------------------------------------
# Sweep files

SWEEP_ODD_KEYS = ["", "a..b", "env.", ".env", "ars.nope", "seed", "env.drop_height.x", "iterations.x"]
SWEEP_ODD_KEYS += ["env", "ars", "a\nb", "nope", "env.nope.x"]
OVERRIDE_KEYS = st.one_of(
    st.sampled_from([".".join(p) for p in LEAVES]), st.sampled_from(SWEEP_ODD_KEYS), KEYS
)


@st.composite
def section_override(draw, section: str) -> dict:
    """An override of a whole nested object (`"env": {...}`), with plausible values."""
    names = [p[1] for p in LEAVES if p[0] == section and len(p) == 2]
    chosen = draw(st.lists(st.sampled_from(names), max_size=len(names), unique=True))
    return {name: draw(PLAUSIBLE[(section, name)]) for name in chosen}


def override_values(key: str) -> st.SearchStrategy:
    path = tuple(key.split("."))
    if path in PLAUSIBLE:
        return st.one_of(PLAUSIBLE[path], PLAUSIBLE[path], PLAUSIBLE[path], EDGE, WEIRD)
    if key in ("env", "ars"):
        return st.one_of(section_override(key), WEIRD)
    return WEIRD


@st.composite
def override_sets(draw, max_size: int = 2) -> dict:
    keys = draw(st.lists(OVERRIDE_KEYS, min_size=1, max_size=max_size, unique=True))
    return {key: draw(override_values(key)) for key in keys}


@st.composite
def grids(draw) -> Any:
    keys = draw(st.lists(OVERRIDE_KEYS, max_size=3, unique=True))
    grid = {key: draw(st.lists(override_values(key), min_size=1, max_size=3)) for key in keys}
    if keys and draw(st.integers(0, 5)) == 0:  # a value that is not a non-empty list
        grid[keys[0]] = draw(st.just([]) | WEIRD)
    return grid if draw(st.integers(0, 10)) else draw(WEIRD)


SWEEP_BASES = (SWEEP, {"base": TINY}, {}, {"base": TINY, "grid": {"iterations": [2, 4]}})


@st.composite
def sweep_files(draw) -> dict[str, bytes]:
    """The files of a sweep (relative path -> bytes): `sweeps/sweep.json`, maybe `sweeps/bad.json`;
    `configs/quick.json` is always there, as in experiments/."""
    files = {}
    spec = copy.deepcopy(draw(st.sampled_from(SWEEP_BASES)))
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.sampled_from(["base", "grid", "grid", "list", "list", "seeds", "solved", "drop", "odd"]))
        if op == "base":
            names = ["../configs/quick.json", "nope.json", "", ".", "../configs", "bad.json", "a\x00b"]
            spec["base"] = draw(st.one_of(st.sampled_from(names), config_docs(max_ops=1), WEIRD))
            if spec["base"] == "bad.json":
                files["sweeps/bad.json"] = draw(json_files(config_docs()))
        elif op == "grid":
            spec["grid"] = draw(grids())
        elif op == "list":
            spec["list"] = draw(st.lists(override_sets(), max_size=3) | st.lists(WEIRD, max_size=2) | WEIRD)
        elif op == "seeds":
            good = st.lists(st.integers(0, 5), min_size=1, max_size=3)
            odd = st.lists(EDGE | SCALARS, max_size=3)
            spec["seeds"] = draw(st.one_of(good, good, odd, WEIRD))
        elif op == "solved":
            spec["solved_success"] = draw(st.one_of(st.floats(0.0, 1.0), EDGE, SCALARS))
        elif op == "drop" and spec:
            del spec[draw(st.sampled_from(sorted(spec)))]
        elif op == "odd":
            spec[draw(KEYS)] = draw(SCALARS)
    files["sweeps/sweep.json"] = draw(json_files(st.just(spec), json_share=30))
    return files


def _expected_runs(path: Path) -> list[tuple[dict, int, dict]]:
    """(overrides, seed, raw config) of every run, as the sweep file describes them."""
    spec = json.loads(path.read_bytes())
    base = spec.get("base", {})
    if isinstance(base, str):
        base = json.loads((path.parent / base).read_bytes())
    grid = spec.get("grid", {})
    combos = [dict(zip(grid, v, strict=True)) for v in itertools.product(*grid.values())] if grid else []
    out = []
    for overrides in combos + spec.get("list", []) or [{}]:
        for seed in spec.get("seeds", [0]):
            raw = copy.deepcopy(base)
            for key, value in overrides.items():
                _put(raw, tuple(key.split(".")), copy.deepcopy(value))
            out.append((overrides, seed, {**raw, "seed": seed}))
    return out


def _check_sweep_files(files: dict[str, bytes]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "configs").mkdir()
        (folder / "sweeps").mkdir()
        (folder / "configs" / "quick.json").write_text(json.dumps(QUICK))
        for rel, data in files.items():
            (folder / rel).write_bytes(data)
        before = _listing(folder)
        path, out = folder / "sweeps" / "sweep.json", folder / "out"
        code, stdout, stderr = _main(["sweep", str(path), "--out", str(out), "--dry-run"])
        assert _listing(folder) == before, "the dry run wrote something"
        assert code in (0, 2), (code, stderr)
        if code == 2:
            message = _assert_one_line_error(stdout, stderr)
            event(f"rejected: {message[:14]}")
            assert message.startswith("sweep"), message
            return
        assert stderr == ""
        runs, _ = plan(path)
        event(f"accepted, {min(len(runs), 3)}{'+' if len(runs) > 3 else ''} runs")
        assert stdout.splitlines() == [str(out / name) for name, _, _ in runs]
        names = [name for name, _, _ in runs]
        assert len(set(names)) == len(names), "two runs would share a folder"
        for name in names:
            assert name.isprintable() and "/" not in name and name not in (".", ".."), name
            assert len(name.encode()) <= NAME_MAX and Path(name).name == name, name
        expected = _expected_runs(path)
        assert [(o, c.seed) for _, o, c in runs] == [(o, s) for o, s, _ in expected]
        for (_, _, raw), (_, _, cfg) in zip(expected, runs, strict=True):
            assert from_dict(raw) == cfg
            assert_runnable(cfg)


# Every env and ars field overridden as one object each: a run name longer than a file name may be.
ALL_FIELDS = {k: v for k, v in to_dict(TrainConfig()).items() if k in ("env", "ars")}


def _sweep(spec: dict, **files: bytes) -> dict[str, bytes]:
    """A sweep file's spec, and other files of its folder by name (`bad=...` is sweeps/bad.json)."""
    return {
        "sweeps/sweep.json": json.dumps(spec).encode(),
        **{f"sweeps/{k}.json": v for k, v in files.items()},
    }


SWEEP_REGRESSIONS = [
    # A value listed twice in a grid, or a seed listed twice: two runs silently shared one folder.
    _sweep({"base": TINY, "grid": {"ars.step_size": [0.1, 0.1]}}),
    _sweep({"base": TINY, "seeds": [0, 0]}),
    _sweep({"base": TINY, "grid": {"iterations": [2]}, "list": [{"iterations": 2}]}),
    # A whole-object override, then a dotted key below it: the second run's value leaked into the
    # first run's override set (and so into its name and summary row) through the shared object.
    _sweep({"base": TINY, "grid": {"env": [{"drop_height": 0.1}], "env.start_tilt_deg": [0.0, 0.5]}}),
    # A run name longer than NAME_MAX bytes: the run folder could not be created.
    _sweep({"base": TINY, "list": [ALL_FIELDS, {**ALL_FIELDS, "iterations": 3}]}),
    # Keys that are no dotted path: "sweep override {'': 1}: : unknown key", and a two-line message.
    _sweep({"base": TINY, "grid": {"": [1]}}),
    _sweep({"base": TINY, "grid": {"env..drop_height": [0.1]}}),
    _sweep({"base": TINY, "list": [{"a\nb": 1}]}),
    # A non-UTF-8 sweep file, or base file; a NUL in the base file name: tracebacks.
    {"sweeps/sweep.json": b'{"seeds": [0], "\xff": 1}'},
    _sweep({"base": "bad.json"}, bad=b'{"seed": 0, "\xfe": 1}'),
    _sweep({"base": "a\x00b"}),
    _sweep({"base": "bad.json"}, bad=b'{"iterations": 1' + b"0" * 5000 + b"}"),
    # Deep nesting: deepcopy of the base raised RecursionError.
    {"sweeps/sweep.json": b'{"base": {"env": ' + b"[" * 900 + b"]" * 900 + b"}}"},
    # A seed that PRNGKey cannot tell apart from seed 0.
    _sweep({"base": TINY, "seeds": [4294967296]}),
    # 10 keys of 10 values: 1e10 runs were expanded in memory before any check.
    _sweep({"base": TINY, "grid": {".".join(p): list(range(1, 11)) for p in LEAVES[:10]}}),
]


@settings(FUZZ, max_examples=500)
@given(files=sweep_files())
@examples("files", SWEEP_REGRESSIONS)
def test_generated_sweeps_run_or_fail_in_one_line(files):
    _check_sweep_files(files)


def test_largest_accepted_config_traces():
    """At the int32 limits the config checks allow, the ARS iteration and the evaluation still trace
    (jax.eval_shape: no compile); one simulation step more per rollout is rejected."""
    limit = {
        "seed": SEED_MAX,
        "iterations": INT32_MAX // 2,  # 2 episodes per iteration
        "evaluation": {"episodes": 1},
        "runtime": {"num_devices": 1, "chunk_control_steps": 1},
        "env": {"horizon_steps": INT32_MAX // 2},  # 2 rollouts of this many steps
        "ars": {"num_directions": 1, "top_directions": 1},
    }
    cfg = from_dict(limit)
    with pytest.raises(ConfigError, match=r"^ars\.num_directions: "):
        from_dict({**limit, "env": {"horizon_steps": INT32_MAX // 2 + 1}})
    with pytest.raises(ConfigError, match=r"^iterations: "):
        from_dict({**limit, "iterations": INT32_MAX // 2 + 1})
    with pytest.raises(ConfigError, match=r"^seed: "):
        from_dict({**limit, "seed": SEED_MAX + 1})
    assert_runnable(cfg)
    _, ars, evaluate = build(cfg)
    state = ars.init(cfg.seed)
    new_state, metrics = jax.eval_shape(ars.iteration, state)
    assert new_state.episodes.dtype == np.int32 and metrics["sim_steps"].dtype == np.int32
    conditions = Conditions.nominal(cfg.env.drop_height, cfg.evaluation.episodes, np)
    key = jax.random.PRNGKey(cfg.seed + 1)
    lengths, returns = jax.eval_shape(evaluate, ars.policy(state), key, conditions)
    assert lengths.shape == returns.shape == (1,)
