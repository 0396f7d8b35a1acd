"""Run configuration: frozen dataclasses, loaded from JSON and validated before anything is computed.

A config file is a JSON object whose keys are the fields of `TrainConfig`: `seed`, `iterations` and
one nested object per concern, with the fields of `EnvParams` (`env`), `ConditionRanges`
(`conditions`; ranges are [low, high] lists), `ARSConfig` (`ars`), `PolicyConfig` (`policy`),
`EvaluationConfig` (`evaluation`) and `RuntimeConfig` (`runtime`). Missing keys take the defaults
below; keys of the older, flatter layout are read at their new places (`MOVED_KEYS`). An unknown
key, a value of the wrong type, or a value out of range raises `ConfigError` naming the key's dotted path
(a key that is empty or holds unprintable characters is named as a JSON string, e.g. `"a\\nb"`).

Beyond each field's own range, a config must fit what training does with it later, so that an accepted
config cannot fail or overflow after the run started: JAX runs in 32-bit mode, so every float must be a
float32 (finite, no underflow to zero) and the counters and step sums a config implies must fit int32
(`INT32_MAX`); the seed must be a distinct 32-bit PRNG key (`SEED_MAX`); and batch sizes and device
counts have generous upper bounds (`MAX_DIRECTIONS`, `MAX_EVAL_EPISODES`, `MAX_DEVICES`,
`MAX_CHUNK_CONTROL_STEPS`) so that one config cannot ask for absurd memory or time.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from pathlib import Path
from typing import Any

from hopper_mjx.conditions import ConditionRanges
from hopper_mjx.env import EnvParams
from hopper_mjx.rollout import control_steps, stepped_batch

INT32_MAX = 2**31 - 1
"""JAX runs in 32-bit mode: the iteration and episode counters (`ARSState`), the per-episode step
counter (`State.steps`, compared with `env.horizon_steps`) and the per-iteration step sums
(`sim_steps`, `sim_steps_computed`) are int32; a larger value would wrap around or fail to trace."""
SEED_MAX = 2**32 - 2
"""`jax.random.PRNGKey(seed)` keeps only the low 32 bits of a seed (seed 2**32 gives the key of seed 0,
and 2**63 fails); training draws from `PRNGKey(seed)` and evaluation from `PRNGKey(seed + 1)`, so both
must be distinct 32-bit keys."""
FLOAT32_MAX = 3.4028234663852886e38
"""Largest float32: every float of a config ends up in a float32 JAX array, where a larger value is inf."""
FLOAT32_TINY = 1.1754943508222875e-38
"""Smallest normal float32: XLA on the CPU reads smaller (subnormal) values as zero, so a "> 0" check
passed in Python would fail in the simulation (1e-40 > 0 is False in a jitted function)."""
MAX_DIRECTIONS = 65536
"""ARS simulates 2 * num_directions rollouts at once; at about 8 KB of `mjx.Data` each (more for the
loop's carries), 65536 directions already ask for gigabytes. The paper uses 32."""
MAX_EVAL_EPISODES = 65536
"""Evaluation simulates all `evaluation.episodes` at once: the same memory bound as `MAX_DIRECTIONS`."""
MAX_DEVICES = 1024
"""XLA's CPU client creates every requested device up front: 4096 take seconds and 600 MB, 100000 did
not finish in minutes and took 4 GB; 2**31 fails. 1024 is far beyond one machine's accelerators.
`"all"` may mean up to this many, which the int32 bound on padded batches assumes."""
MAX_CHUNK_CONTROL_STEPS = 1_000_000
"""A chunk of control steps always runs to its end, even after every episode in it has ended, so a
chunk far beyond the horizon only costs time: 1e6 control steps is 1000 s at the default 1 kHz, 50
times the task's horizon."""
MAX_NESTING = 32
"""Deepest nesting of objects and lists accepted in a config or sweep file (a config needs 2, a sweep
about 5): deeper documents would exhaust Python's recursion limit when copied or printed."""


SOLVED_SUCCESS = 0.9
"""The paper's "solved": at least 9 of 10 evaluation episodes stand the whole horizon."""


class ConfigError(ValueError):
    """A config value that cannot be used; the message starts with the key's dotted path."""


@dataclasses.dataclass(frozen=True)
class ARSConfig:
    """The search (Mania et al. 2018 names: N, b, alpha, nu, and the optimiser that applies the step).

    The defaults are paper.json's: step 0.05 and noise 0.1, affordable once the search is symmetric
    (`PolicyConfig.symmetric`; the paper's 0.02 / 0.03 left plain and symmetric ARS below 1.5 s for
    thousands of episodes here).

    `directions_per_condition` > 1 splits the directions into groups of that many that share one
    start and one draw of the conditions, and takes the top directions within each group (the same
    share of every group). With conditions drawn per direction (1, the paper's case when conditions
    are fixed), the ranking by max(r+, r-) compares directions under different conditions: it keeps
    the ones that drew an easy drop or no push, whose r+ and r- often both reach the horizon and
    carry no signal, and drops the ones that met a hard condition.

    `noise_std_end` (None: the noise stays `noise_std`) moves the noise linearly from `noise_std` to
    that value over `noise_decay` [start iteration, iterations]: a large noise finds a standing policy
    from zero, but near one it measures a much-smoothed return (every perturbed policy falls far
    sooner than the policy itself), and a smaller one measures the policy's own neighbourhood.

    `returns_std_within_groups` (groups only) divides the step by the std of the used returns around
    their group's mean instead of around the mean of all: when the groups' conditions spread the
    returns (pushes at 2-15 s end episodes seconds apart), the std of all returns measures that
    spread, not the differences between directions that the step is made of, and shrinks the step.

    `rollout_solver_tolerance` and `rollout_solver_ls_iterations` (None: as the MJCF has them)
    replace the Newton solver's settings in the perturbed rollouts only: a looser tolerance lets a
    step's solver stop sooner (1e-5 with 3 line-search steps: the same previous_robust_stage2.json iterations,
    same directions, starts and conditions, took a median 0.78 of the time, measured with
    benchmarks/rollout_solver.py; a 1 m drop's position 1.5 s later moves by 3 um). The rollouts
    only rank directions; every evaluation (in training, and `hopper-mjx evaluate` on both engines)
    runs the model as written, so a run's reported success is measured on the physics of every table.
    """

    num_directions: int = 32
    top_directions: int = 16
    step_size: float = 0.05
    noise_std: float = 0.1
    optimizer: str = "sgd"
    directions_per_condition: int = 1
    noise_std_end: float | None = None
    noise_decay: tuple[int, int] = (0, 0)
    returns_std_within_groups: bool = False
    rollout_solver_tolerance: float | None = None
    rollout_solver_ls_iterations: int | None = None

    def validate(self) -> None:
        group = self.directions_per_condition
        checks = {
            "num_directions": 1 <= self.num_directions <= MAX_DIRECTIONS,
            "top_directions": 1 <= self.top_directions <= self.num_directions,
            "directions_per_condition": 1 <= group <= self.num_directions,
            "step_size": self.step_size > 0,
            "noise_std": self.noise_std > 0,
            "noise_std_end": self.noise_std_end is None or self.noise_std_end > 0,
            "noise_decay": all(0 <= v <= 1_000_000 for v in self.noise_decay),
            "optimizer": self.optimizer in ("sgd", "adam"),
            "rollout_solver_tolerance": self.rollout_solver_tolerance is None
            or 0 < self.rollout_solver_tolerance < 1,
            "rollout_solver_ls_iterations": self.rollout_solver_ls_iterations is None
            or 1 <= self.rollout_solver_ls_iterations <= 1000,
        }
        _raise_first(checks, self)
        groups = self.num_directions // group
        if self.num_directions % group or (group > 1 and self.top_directions % groups):
            raise ConfigError(
                f"directions_per_condition: {group} must divide num_directions ({self.num_directions})"
                f" into groups that each keep the same number of the top_directions ({self.top_directions})"
            )
        if self.returns_std_within_groups and group == 1:
            raise ConfigError(
                "returns_std_within_groups: true needs groups (directions_per_condition > 1): a group of"
                " one direction has only its own two returns"
            )


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """What the linear policy is: its inputs, its symmetry and the unit of its output.

    `normalize_observations`: whiten the observations by the running mean and std of every state
    visited (ARS V2) instead of acting on them raw (V1).
    `symmetric` restricts W to linear policies that respect the hopper's D4 symmetry
    (hopper_mjx.symmetry): 56 free parameters instead of 352, and symmetric motions (the drop, the
    bounce) can no longer excite tilting cable patterns.
    `action_scale` maps the policy's output to the action's metres (`env.action_meaning`): 0.01 makes
    W x ~ 1 a 1 cm target offset for "target" (the rest lengths span 12 cm); for "change" 3e-4 made
    W x ~ 1 full motor speed at 1000 Hz (0.3 mm per 1 ms). Either way W stays of order one.
    """

    normalize_observations: bool = True
    symmetric: bool = True
    action_scale: float = 0.01

    def validate(self) -> None:
        _raise_first({"action_scale": self.action_scale > 0}, self)


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """How the noiseless policy is judged during training, and when that ends the run.

    Every `every` iterations (and at the end) the policy is evaluated on `episodes` seeded drops, under
    conditions drawn from the config's ranges. `stop_when_solved` > 0 ends the run, as if its budget
    were spent, after that many consecutive evaluations in which at least `SOLVED_SUCCESS` of the
    episodes reached the horizon (0: never). With `same_episodes` every evaluation runs the same
    seeded episodes (starts and conditions), so that under randomised conditions the evaluations,
    and the best policy picked from them, compare policies rather than draws; by default each
    evaluation draws its own.
    """

    every: int = 10
    episodes: int = 10
    stop_when_solved: int = 0
    same_episodes: bool = False

    def validate(self) -> None:
        checks = {
            "every": self.every >= 1,
            "episodes": 1 <= self.episodes <= MAX_EVAL_EPISODES,
            "stop_when_solved": 0 <= self.stop_when_solved <= INT32_MAX,
        }
        _raise_first(checks, self)


@dataclasses.dataclass(frozen=True)
class RuntimeConfig:
    """How the run uses the machine; none of it changes what is learned (up to float round-off).

    `num_devices`: how many JAX devices share the rollouts (counted over all processes), or "all"; on a
    CPU machine each core is made a device. `distributed`: join the other processes of a multi-process
    run (hopper_mjx.distributed) before anything else. These two (`LAYOUT_KEYS`) may differ when a run
    is resumed. `chunk_control_steps`: control steps simulated between two checks for ended episodes
    (and compactions of the live ones); `checkpoint_every` iterations a checkpoint is written (and at
    the end).
    """

    num_devices: int | str = "all"
    distributed: bool = False
    chunk_control_steps: int = 100
    checkpoint_every: int = 10

    def validate(self) -> None:
        checks = {
            "num_devices": self.num_devices == "all"
            or (isinstance(self.num_devices, int) and 1 <= self.num_devices <= MAX_DEVICES),
            "chunk_control_steps": 1 <= self.chunk_control_steps <= MAX_CHUNK_CONTROL_STEPS,
            "checkpoint_every": self.checkpoint_every >= 1,
        }
        _raise_first(checks, self)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A whole training run, one section per concern: the task (`env`, and the per-episode
    `conditions` it is trained under), the search (`ars`), the policy, its evaluation, and the machine
    (`runtime`). `iterations` is the budget. `start_from` (a path to a policy file, relative to the
    working directory) starts the search from that policy instead of from W = 0
    (hopper_mjx.warm_start); the file must stay there while the run may still be resumed."""

    seed: int = 0
    iterations: int = 100
    start_from: str | None = None
    env: EnvParams = dataclasses.field(default_factory=EnvParams)
    conditions: ConditionRanges = dataclasses.field(default_factory=ConditionRanges)
    ars: ARSConfig = dataclasses.field(default_factory=ARSConfig)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)
    evaluation: EvaluationConfig = dataclasses.field(default_factory=EvaluationConfig)
    runtime: RuntimeConfig = dataclasses.field(default_factory=RuntimeConfig)

    def validate(self) -> None:
        checks = {
            "seed": 0 <= self.seed <= SEED_MAX,
            "iterations": 1 <= self.iterations <= INT32_MAX,
            "start_from": self.start_from is None or (self.start_from != "" and "\0" not in self.start_from),
        }
        _raise_first(checks, self)
        self._validate_budget()

    def _validate_budget(self) -> None:
        """The int32 quantities that the env, algorithm and runtime settings imply together.

        Mirrors hopper_mjx.rollout / ars: a training rollout runs `control_steps(...)` control steps of
        `period` simulation steps (the horizon rounded up to whole chunks), 2 * num_directions of them
        per iteration, padded to a multiple of the device count, and each device's share to a multiple
        of its largest step group (`rollout.stepped_batch`); their steps are summed in int32.
        """
        env, ars, runtime = self.env, self.ars, self.runtime
        period = env.control_period()
        if period > env.horizon_steps:
            raise ConfigError(
                f"env.control_frequency_hz: {env.control_frequency_hz} Hz is a control period of {period} "
                f"simulation steps, longer than the whole episode (env.horizon_steps = {env.horizon_steps})"
            )
        episodes = self.iterations * 2 * ars.num_directions
        if episodes > INT32_MAX:
            raise ConfigError(
                f"iterations: {self.iterations} iterations of 2 x {ars.num_directions} episodes "
                f"(ars.num_directions) are {episodes} episodes, more than the int32 episode counter "
                f"holds ({INT32_MAX})"
            )
        rollout_steps = control_steps(env.horizon_steps, period, runtime.chunk_control_steps) * period
        devices = MAX_DEVICES if runtime.num_devices == "all" else int(runtime.num_devices)
        rows = max(
            stepped_batch(2 * ars.num_directions, d)
            for d in (range(1, devices + 1) if runtime.num_devices == "all" else (devices,))
        )
        if rollout_steps * rows > INT32_MAX:
            raise ConfigError(
                f"ars.num_directions: 2 x {ars.num_directions} rollouts (padded to {rows} for up to "
                f"{devices} devices) of up to {rollout_steps} simulation steps each (env.horizon_steps "
                f"rounded up to whole runtime.chunk_control_steps) are "
                f"{rollout_steps * rows} steps per iteration, more than the int32 step sums hold "
                f"({INT32_MAX}); lower one of them"
            )


def _raise_first(checks: dict[str, bool], obj: Any) -> None:
    for name, ok in checks.items():
        if not ok:
            raise ConfigError(f"{name}: value {show(getattr(obj, name))} is out of range")


def show(value: Any, limit: int = 80) -> str:
    """`repr(value)` for an error message: one line, at most about `limit` characters, and never an
    error itself (a 5000-digit int, a structure too deep to print)."""
    try:
        text = repr(value)
    except ValueError:  # int too long for str(): sys.get_int_max_str_digits()
        return f"<int of {value.bit_length()} bits>"
    except RecursionError:
        return f"<{type(value).__name__} nested too deep to print>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def key_name(key: Any) -> str:
    """A document's key as it appears in a dotted path: itself, or as a JSON string when it is empty or
    holds unprintable characters (a newline in a key must not break the one-line error message)."""
    key = str(key)
    return key if key and key.isprintable() else json.dumps(key)


def _as_float(path: str, value: int | float) -> float:
    if isinstance(value, int) and abs(value) > FLOAT32_MAX:
        raise ConfigError(f"{path}: {show(value)} is beyond the float32 range (+-{FLOAT32_MAX:.7g})")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{path}: must be a finite number, got {value!r}")
    if abs(value) > FLOAT32_MAX:
        raise ConfigError(f"{path}: {value!r} is beyond the float32 range (+-{FLOAT32_MAX:.7g})")
    if value != 0.0 and abs(value) < FLOAT32_TINY:
        raise ConfigError(f"{path}: {value!r} is zero in float32 (smallest magnitude {FLOAT32_TINY:.7g})")
    return value


def _check_type(path: str, value: Any, hint: Any) -> Any:
    """Return `value` as the type `hint` asks for, or raise ConfigError naming `path`."""
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, path + ".")
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    for option in options:
        if option is type(None) and value is None:
            return None
        if typing.get_origin(option) is tuple and isinstance(value, list | tuple):
            items = typing.get_args(option)
            if len(items) == 2 and items[1] is Ellipsis:  # tuple[int, ...]: any length
                items = (items[0],) * len(value)
            if len(value) != len(items):
                raise ConfigError(f"{path}: expected a list of {len(items)} numbers, got {show(value)}")
            return tuple(_check_type(path, v, t) for v, t in zip(value, items, strict=True))
        if option is bool and isinstance(value, bool):
            return value
        if option is int and isinstance(value, int) and not isinstance(value, bool):
            if not -(2**63) <= value < 2**63:
                raise ConfigError(f"{path}: {show(value)} does not fit a 64-bit integer")
            return value
        if option is float and isinstance(value, int | float) and not isinstance(value, bool):
            return _as_float(path, value)
        if option is str and isinstance(value, str):
            return value
    names = " or ".join(
        "null" if o is type(None) else "a list" if typing.get_origin(o) is tuple else o.__name__
        for o in options
    )
    raise ConfigError(f"{path}: expected {names}, got {type(value).__name__} {show(value)}")


REMOVED_KEYS: dict[str, Any] = {
    "ars.reward_shift": 0.0,
    "ars.rollout_horizon_steps": None,
    "ars.curriculum_start_height": None,
    "ars.curriculum_increment": 0.1,
    "ars.curriculum_threshold_s": 10.0,
}
"""Fields that did nothing in any config and were removed, with the value every stored config holds
(policy files and run folders written before): that value is accepted and dropped, any other one is
an error, since the run it describes cannot be reproduced. The reward was +1 per upright step, so a
reward shift only rescaled the returns, which ARS's division by their std cancels (or, at 1 and above,
stopped learning or reversed it); the height curriculum and the shorter training horizon were unused."""


def _build(cls: type, raw: Any, prefix: str = "") -> Any:
    if not isinstance(raw, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a JSON object, got {show(raw)}")
    raw = dict(raw)
    for key in [k for k in raw if isinstance(k, str) and prefix + k in REMOVED_KEYS]:
        inert = REMOVED_KEYS[prefix + key]
        if raw[key] != inert or isinstance(raw[key], bool):
            raise ConfigError(
                f"{prefix}{key}: this option was removed; only its former default {show(inert)} is "
                f"accepted (as configs stored before hold it), got {show(raw[key])}"
            )
        del raw[key]
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - names, key=str)
    if unknown:
        raise ConfigError(f"{prefix}{key_name(unknown[0])}: unknown key (known: {', '.join(sorted(names))})")
    values = {key: _check_type(prefix + key, value, hints[key]) for key, value in raw.items()}
    obj = cls(**values)
    try:
        obj.validate()
    except ConfigError as err:
        raise ConfigError(f"{prefix}{err}") from None
    except ValueError as err:
        raise ConfigError(f"{prefix}{err}") from None
    return obj


MOVED_KEYS: dict[str, str] = {
    "eval_every": "evaluation.every",
    "eval_episodes": "evaluation.episodes",
    "stop_when_solved": "evaluation.stop_when_solved",
    "num_devices": "runtime.num_devices",
    "distributed": "runtime.distributed",
    "checkpoint_every": "runtime.checkpoint_every",
    "ars.chunk_control_steps": "runtime.chunk_control_steps",
    "ars.normalize_observations": "policy.normalize_observations",
    "ars.symmetric_policy": "policy.symmetric",
    "ars.action_scale": "policy.action_scale",
}
"""Where each key of the layout before the grouping by concern lives now. Every config, policy file,
run folder and sweep written before holds the old keys; they load unchanged, with the same meaning."""


def build(cls: type, raw: Any) -> Any:
    """A frozen config dataclass of another tool (`hopper_mjx.ppo`) from JSON, checked as a training
    config is: unknown keys, wrong types and out-of-range values stop with a message naming the key."""
    return _build(cls, raw)


def migrate(raw: Any) -> Any:
    """`raw` with every `MOVED_KEYS` key at its new place (a copy); a key given at both places is an
    error, since the two could disagree. Anything that is not an object is left for `_build` to name."""
    if not isinstance(raw, dict):
        return raw
    doc = {key: dict(value) if isinstance(value, dict) else value for key, value in raw.items()}
    for old, new in MOVED_KEYS.items():
        *old_section, old_leaf = old.split(".")
        source = doc.get(old_section[0]) if old_section else doc
        if not isinstance(source, dict) or old_leaf not in source:
            continue
        section, leaf = new.split(".")
        target = doc.setdefault(section, {})
        if not isinstance(target, dict):
            continue
        if leaf in target:
            raise ConfigError(f"{old}: this key moved to {new}, which the config also sets; keep one")
        target[leaf] = source.pop(old_leaf)
    return doc


def from_dict(raw: dict[str, Any]) -> TrainConfig:
    return _build(TrainConfig, migrate(raw))


def check_nesting(doc: Any, what: str, limit: int = MAX_NESTING) -> None:
    """Raise ConfigError (prefixed `what`) when objects and lists nest deeper than `limit`; iterative,
    so it works at any depth."""
    stack = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            if depth > limit:
                raise ConfigError(f"{what}: objects and lists nest deeper than {limit} levels")
            children = node.values() if isinstance(node, dict) else node
            stack.extend((child, depth + 1) for child in children)


def read_json(path: str | Path, what: str = "config") -> Any:
    """The parsed JSON document in `path`; every way a file can be unusable (missing, unreadable, not
    UTF-8, not JSON, an integer too long to parse, nested too deep) is a ConfigError prefixed `what`."""
    shown = key_name(path)  # a file name from a sweep file may hold a newline or a NUL
    try:
        data = Path(path).read_bytes()
    except (OSError, ValueError) as err:  # ValueError: a NUL character in the path
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        raise ConfigError(f"{what}: cannot read {shown}: {reason}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{what}: {shown} is not UTF-8 text ({err.reason} at byte {err.start})") from None
    try:
        doc = json.loads(text)
    except RecursionError:
        raise ConfigError(f"{what}: objects and lists nest deeper than {MAX_NESTING} levels") from None
    except ValueError as err:  # JSONDecodeError, or an integer longer than Python parses (4300 digits)
        raise ConfigError(f"{what}: {shown} is not valid JSON: {err}") from None
    check_nesting(doc, what)
    return doc


def load(path: str | Path) -> TrainConfig:
    """Read and validate a JSON config; every problem surfaces as ConfigError."""
    return from_dict(read_json(path, "config"))


LAYOUT_KEYS = ("num_devices", "distributed")
"""The `runtime` fields that choose the hardware, not the experiment: a run may be resumed with others."""


def given(config: str | Path | dict[str, Any] | TrainConfig | None) -> TrainConfig:
    """A config however a caller hands it over (a path, a JSON object, itself; None: the defaults, the
    paper's task), validated: the ecosystem environments take any of these."""
    if config is None:
        return TrainConfig()
    if isinstance(config, TrainConfig):
        return config
    if isinstance(config, dict):
        return from_dict(config)
    return load(config)


def same_experiment(a: TrainConfig, b: TrainConfig) -> bool:
    """Equal in everything but the device layout (runtime's LAYOUT_KEYS)."""

    def without_layout(cfg: TrainConfig) -> TrainConfig:
        runtime = dataclasses.replace(cfg.runtime, **{k: None for k in LAYOUT_KEYS})
        return dataclasses.replace(cfg, runtime=runtime)

    return without_layout(a) == without_layout(b)


def to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """The config as its JSON document holds it (ranges as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def to_json(cfg: TrainConfig) -> str:
    """The config's JSON document as configs are written by hand: one key per line, each range on
    the line of its key (json's indent would give every number a line of its own)."""

    def block(value: Any, indent: str) -> str:
        if not isinstance(value, dict):
            return json.dumps(value)
        inner = indent + "  "
        lines = [f"{inner}{json.dumps(k)}: {block(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(lines) + f"\n{indent}}}"

    return block(to_dict(cfg), "") + "\n"
