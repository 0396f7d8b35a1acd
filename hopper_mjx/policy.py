"""A trained linear policy as a small, dependency-free file (numpy .npz) that anyone can load.

The file holds W, the whitening mean and std, the action scale, the run's config and the task's
interface (`HopperPhysics.interface`: observation order and axes, action meaning and limits, control
rate) as JSON: enough to act without orbax, without the training code or in another simulator, and to
know what task the policy was trained on; and `hopper_mjx_version`, the version that wrote it. Its
`info` says where in its run it was taken (iteration, episodes, and `observations`: how many states
the whitening statistics were computed from, which a run that starts from the file needs to keep
updating them at the right pace).

Format 1 files predate `env.observation_frame` and `env.action_meaning`; their configs are read with
the behaviour of that time ("world", "change").
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx import __version__, files
from hopper_mjx.env import ACTION_SIZE, OBS_SIZE
from hopper_mjx.tasks import observation_count

FORMAT_VERSION = 2
FORMAT_1_ENV = {"observation_frame": "world", "action_meaning": "change"}


class PolicyFileError(ValueError):
    """A policy file that cannot be used; the message names the file and the problem."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LinearPolicy:
    """action = action_scale * W (obs - mean) / std  (mean 0 and std 1 for an unwhitened V1 policy)."""

    weights: jax.Array
    mean: jax.Array
    std: jax.Array
    action_scale: float = dataclasses.field(metadata={"static": True})

    def __call__(self, obs: jax.Array) -> jax.Array:
        return self.action_scale * (self.weights @ ((obs - self.mean) / self.std))

    @classmethod
    def zero(cls, action_scale: float = 0.01, observations: int = OBS_SIZE) -> LinearPolicy:
        """The do-nothing policy: the reference every learned policy must beat."""
        n = observations
        return cls(jnp.zeros((ACTION_SIZE, n)), jnp.zeros(n), jnp.ones(n), action_scale)


def save_policy(
    path: str | Path,
    policy: LinearPolicy,
    config: dict[str, Any],
    info: dict[str, Any],
    interface: dict[str, Any] | None = None,
) -> None:
    """Write atomically (temp file, then rename), so a crash never leaves a half-written policy."""
    with files.atomic_path(path) as tmp:
        np.savez(
            tmp,
            format_version=np.int64(FORMAT_VERSION),
            weights=np.asarray(policy.weights, np.float32),
            mean=np.asarray(policy.mean, np.float32),
            std=np.asarray(policy.std, np.float32),
            action_scale=np.float64(policy.action_scale),
            config=np.array(json.dumps(config)),
            info=np.array(json.dumps(info)),
            interface=np.array(json.dumps(interface or {})),
            hopper_mjx_version=np.array(__version__),
        )


def read_fields(path: Path) -> dict[str, np.ndarray]:
    """Every array of a policy file (either kind: this module's, `hopper_mjx.mlp_policy`'s), or a
    PolicyFileError naming the file."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise PolicyFileError(f"{path}: no such policy file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise PolicyFileError(f"{path}: not a readable policy file ({err})") from None


def _json_object(path: Path, fields: dict[str, np.ndarray], name: str) -> dict[str, Any]:
    try:
        value = json.loads(str(fields[name]))
    except json.JSONDecodeError as err:
        raise PolicyFileError(f"{path}: the stored {name} is not valid JSON ({err})") from None
    if not isinstance(value, dict):
        raise PolicyFileError(f"{path}: the stored {name} is not a JSON object")
    return value


def load_info(path: str | Path) -> dict[str, Any]:
    """A policy file's `info` ({} for a file without one)."""
    path = Path(path)
    fields = read_fields(path)
    return _json_object(path, fields, "info") if "info" in fields else {}


def _task_observations(config: dict[str, Any]) -> int:
    """The observations the stored config's task adds after the body's (none for standing, as in a
    file written before tasks existed)."""
    env = config.get("env")
    task = env.get("task") if isinstance(env, dict) else None
    if not isinstance(task, dict):
        return 0
    phase = task.get("phase_hz", 0.0)
    return observation_count(str(task.get("name", "stand")), phase if isinstance(phase, int | float) else 0.0)


def load_policy(path: str | Path) -> tuple[LinearPolicy, dict[str, Any]]:
    """Read a policy file; returns the policy and the config it was trained with."""
    path = Path(path)
    fields = read_fields(path)
    missing = {"weights", "mean", "std", "action_scale", "config"} - set(fields)
    if missing:
        raise PolicyFileError(f"{path}: missing fields {sorted(missing)}")
    weights, mean, std = fields["weights"], fields["mean"], fields["std"]
    if any(a.dtype.kind not in "fiu" for a in (weights, mean, std, fields["action_scale"])):
        raise PolicyFileError(f"{path}: W, mean, std and action_scale must be numbers")
    config = _json_object(path, fields, "config")
    n = OBS_SIZE + _task_observations(config)
    if weights.shape != (ACTION_SIZE, n) or mean.shape != (n,) or std.shape != (n,):
        raise PolicyFileError(
            f"{path}: shapes W{weights.shape}, mean{mean.shape}, std{std.shape} do not match its "
            f"task's W({ACTION_SIZE}, {n}), mean({n},), std({n},)"
        )
    if not (np.all(np.isfinite(weights)) and np.all(np.isfinite(mean)) and np.all(std > 0)):
        raise PolicyFileError(f"{path}: non-finite weights or mean, or a std that is not positive")
    scale = fields["action_scale"]
    if scale.shape != () or not np.isfinite(scale) or scale <= 0:
        raise PolicyFileError(f"{path}: action_scale must be one positive number, got {scale!r}")
    version = fields.get("format_version", np.int64(1))
    if version.shape == () and version.dtype.kind in "iu" and int(version) < 2:
        env = config.get("env", {})
        if isinstance(env, dict):
            config["env"] = {**FORMAT_1_ENV, **env}
    policy = LinearPolicy(jnp.asarray(weights), jnp.asarray(mean), jnp.asarray(std), float(scale))
    return policy, config
