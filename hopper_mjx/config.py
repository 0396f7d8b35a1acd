"""Run configuration: frozen dataclasses, loaded from JSON and validated before anything is computed.

A config file is a JSON object whose keys are the fields of `TrainConfig`; `env` and `ars` are nested
objects with the fields of `EnvParams` and `ARSConfig`. Missing keys take the defaults below. An unknown
key, a value of the wrong type, or a value out of range raises `ConfigError` naming the key's dotted path.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from pathlib import Path
from typing import Any

from hopper_mjx.env import EnvParams


class ConfigError(ValueError):
    """A config value that cannot be used; the message starts with the key's dotted path."""


@dataclasses.dataclass(frozen=True)
class ARSConfig:
    """ARS hyperparameters (Mania et al. 2018 names: N, b, alpha, nu).

    `symmetric_policy` restricts the search to linear policies that respect the hopper's D4 symmetry
    (hopper_mjx.symmetry): 56 free parameters instead of 352, and symmetric motions (the drop, the
    bounce) can no longer excite tilting cable patterns.
    `action_scale` maps the policy's output to metres of target change per control step: the motor
    covers 0.3 mm per 1 ms, so W x ~ 1 is full motor speed at 1000 Hz, and W stays of order one.
    `rollout_horizon_steps` optionally cuts training rollouts shorter than the task's horizon (evaluation
    always uses the task's). `curriculum_*`: when `curriculum_start_height` is set, training drops start
    at that height and rise by `curriculum_increment` after every iteration whose mean episode length
    reaches `curriculum_threshold_s`, up to the task's drop height.
    """

    num_directions: int = 32
    top_directions: int = 16
    step_size: float = 0.02
    noise_std: float = 0.03
    reward_shift: float = 0.0
    normalize_observations: bool = True
    symmetric_policy: bool = True
    action_scale: float = 3e-4
    optimizer: str = "sgd"
    chunk_control_steps: int = 100
    rollout_horizon_steps: int | None = None
    curriculum_start_height: float | None = None
    curriculum_increment: float = 0.1
    curriculum_threshold_s: float = 10.0

    def validate(self) -> None:
        checks = {
            "num_directions": self.num_directions >= 1,
            "top_directions": 1 <= self.top_directions <= self.num_directions,
            "step_size": self.step_size > 0,
            "noise_std": self.noise_std > 0,
            "reward_shift": math.isfinite(self.reward_shift),
            "action_scale": self.action_scale > 0,
            "optimizer": self.optimizer in ("sgd", "adam"),
            "chunk_control_steps": self.chunk_control_steps >= 1,
            "rollout_horizon_steps": self.rollout_horizon_steps is None or self.rollout_horizon_steps >= 1,
            "curriculum_start_height": self.curriculum_start_height is None
            or self.curriculum_start_height >= 0,
            "curriculum_increment": self.curriculum_increment > 0,
            "curriculum_threshold_s": self.curriculum_threshold_s > 0,
        }
        _raise_first(checks, self)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A whole training run: task, algorithm, budget and bookkeeping.

    `iterations` is the budget; `eval_every` iterations the noiseless policy is evaluated on
    `eval_episodes` seeded drops; `checkpoint_every` iterations a checkpoint is written (and at the end).
    `num_devices`: how many JAX devices share the rollouts, or "all".
    """

    seed: int = 0
    iterations: int = 100
    eval_every: int = 10
    eval_episodes: int = 10
    checkpoint_every: int = 10
    num_devices: int | str = "all"
    env: EnvParams = dataclasses.field(default_factory=EnvParams)
    ars: ARSConfig = dataclasses.field(default_factory=ARSConfig)

    def validate(self) -> None:
        checks = {
            "seed": self.seed >= 0,
            "iterations": self.iterations >= 1,
            "eval_every": self.eval_every >= 1,
            "eval_episodes": self.eval_episodes >= 1,
            "checkpoint_every": self.checkpoint_every >= 1,
            "num_devices": self.num_devices == "all"
            or (isinstance(self.num_devices, int) and self.num_devices >= 1),
        }
        _raise_first(checks, self)


def _raise_first(checks: dict[str, bool], obj: Any) -> None:
    for name, ok in checks.items():
        if not ok:
            raise ConfigError(f"{name}: value {getattr(obj, name)!r} is out of range")


def _check_type(path: str, value: Any, hint: Any) -> Any:
    """Return `value` as the type `hint` asks for, or raise ConfigError naming `path`."""
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, path + ".")
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    for option in options:
        if option is type(None) and value is None:
            return None
        if option is bool and isinstance(value, bool):
            return value
        if option is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if option is float and isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(f"{path}: must be a finite number, got {value!r}")
            return float(value)
        if option is str and isinstance(value, str):
            return value
    names = " or ".join("null" if o is type(None) else o.__name__ for o in options)
    raise ConfigError(f"{path}: expected {names}, got {type(value).__name__} {value!r}")


def _build(cls: type, raw: Any, prefix: str = "") -> Any:
    if not isinstance(raw, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a JSON object, got {raw!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - names)
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    values = {key: _check_type(prefix + key, value, hints[key]) for key, value in raw.items()}
    obj = cls(**values)
    try:
        obj.validate()
    except ConfigError as err:
        raise ConfigError(f"{prefix}{err}") from None
    except ValueError as err:
        raise ConfigError(f"{prefix}{err}") from None
    return obj


def from_dict(raw: dict[str, Any]) -> TrainConfig:
    return _build(TrainConfig, raw)


def load(path: str | Path) -> TrainConfig:
    """Read and validate a JSON config; every problem surfaces as ConfigError."""
    try:
        raw = json.loads(Path(path).read_text())
    except OSError as err:
        raise ConfigError(f"config: cannot read {path}: {err.strerror}") from None
    except json.JSONDecodeError as err:
        raise ConfigError(f"config: {path} is not valid JSON: {err}") from None
    return from_dict(raw)


def to_dict(cfg: TrainConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)
