"""Starting a run from a trained policy file (`TrainConfig.start_from`) instead of from W = 0.

Fine-tuning a policy under new conditions (pushes added to a policy that lands, a wider range of
drops) then costs the new iterations only, not again the ones that found the policy. The run starts
from the file's W and whitening statistics and goes on updating those statistics as if they had been
computed from the file's `info.observations` states (the count of the run that wrote it), so that
they move at the pace they would have moved in that run, rather than being replaced by the first
batch (which would change what the same W does).

What would make the file's W mean something else in this run is an error naming `start_from`: another
observation frame or action meaning, whitened statistics for an unwhitened policy (or the reverse), or
an asymmetric W for a symmetric one. W is rescaled to the config's `policy.action_scale`, so the
starting policy acts exactly as the file's.

A policy of the body's observations alone (a standing policy) may start a task that observes more (the
hop task's command): W reads the new observations as the task starts it (`starting_weights`: nothing,
or the hop task's starting drive), and their whitening statistics
start at mean 0 and the task's own scale (`observation_scale`), as if seen in the file's states, so
that a change of W on them moves the cables as much as a change on the body's observations does.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from hopper_mjx.config import ConfigError, TrainConfig
from hopper_mjx.env import OBS_SIZE, HopperEnv
from hopper_mjx.policy import PolicyFileError, load_info, load_policy
from hopper_mjx.symmetry import equivariant_projection

INTERFACE_KEYS = ("observation_frame", "action_meaning")
"""The `env` fields that decide what W's inputs and outputs are: a W trained under others acts on
other numbers."""


@dataclasses.dataclass(frozen=True)
class Start:
    """A run's first W (in units of the config's action scale) and whitening statistics."""

    weights: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    observations: float


def read_start(cfg: TrainConfig, env: HopperEnv) -> Start | None:
    """The start that `cfg.start_from` names (None for a run from zero), checked against `cfg`."""
    if cfg.start_from is None:
        return None
    path = cfg.start_from
    try:
        policy, stored = load_policy(path)
        info = load_info(path)
    except PolicyFileError as err:
        raise ConfigError(f"start_from: {err}") from None
    stored_env = stored.get("env") if isinstance(stored.get("env"), dict) else {}
    for key in INTERFACE_KEYS:
        theirs, ours = stored_env.get(key), getattr(cfg.env, key)
        if theirs != ours:
            raise ConfigError(
                f"start_from: {path} was trained with env.{key} {theirs!r}; this config has {ours!r}"
            )
    mean, std = np.asarray(policy.mean, np.float64), np.asarray(policy.std, np.float64)
    whitened = not (np.all(mean == 0.0) and np.all(std == 1.0))
    if whitened != cfg.policy.normalize_observations:
        state = "whitens" if whitened else "does not whiten"
        raise ConfigError(
            f"start_from: {path} {state} its observations; this config has policy.normalize_observations "
            f"{cfg.policy.normalize_observations}"
        )
    observations = info.get("observations", 0.0) if whitened else 0.0
    valid_count = isinstance(observations, int | float) and not isinstance(observations, bool)
    if whitened and not (valid_count and math.isfinite(observations) and observations > 0):
        raise ConfigError(
            f"start_from: {path} does not say how many states its whitening statistics come from "
            f"(info.observations, written by this version's training): start from a run's policy file"
        )
    weights = np.asarray(policy.weights, np.float64) * policy.action_scale / cfg.policy.action_scale
    var = std**2
    inputs, extra = weights.shape[1], env.observation_size - OBS_SIZE
    if inputs == OBS_SIZE and extra > 0:
        start = env.task.starting_weights(env, cfg.policy.action_scale)
        weights = np.concatenate([weights, start], axis=1)
        mean = np.pad(mean, (0, extra))
        var = np.concatenate([var, env.task.observation_scale() ** 2])
    elif inputs != env.observation_size:
        raise ConfigError(
            f"start_from: {path}'s policy reads {inputs} observations; this config's task "
            f"({cfg.env.task.name}) gives {env.observation_size}"
        )
    if cfg.policy.symmetric:
        projected = np.asarray(equivariant_projection(env)(jnp.asarray(weights, jnp.float32)))
        if not np.allclose(projected, weights, rtol=1e-4, atol=1e-4 * np.abs(weights).max()):
            raise ConfigError(
                f"start_from: {path}'s W does not respect the hopper's symmetry; this config has "
                "policy.symmetric true"
            )
    return Start(weights, mean, var, float(observations))
