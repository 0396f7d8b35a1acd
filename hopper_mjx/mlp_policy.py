"""A policy learned by Brax PPO as a small numpy file that the Gymnasium environment replays.

The file (.npz) holds the policy network's layers, the observation normaliser's mean and std, the scale
from the network's tanh-squashed output to the task's action (m), the task config it was trained on
(`env` and `conditions`, which `hopper_mjx.gym.TensegrityHopperEnv` takes) and the task's interface
(`HopperPhysics.interface`: observation order and axes, action meaning, control rate), so that nothing
of Brax, Flax or Playground is needed to act:

    action = action_scale_m * tanh(first 8 outputs of MLP((obs - mean) / std))

with swish between the layers and none after the last, as Brax's PPO policy network computes its
deterministic action. Like `hopper_mjx.policy`'s files, it records `hopper_mjx_version` and an `info`
(learner, seed, wall-clock and environment steps at which it was taken).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from hopper_mjx import __version__, files
from hopper_mjx.policy import PolicyFileError, read_fields

KIND = "mlp"


def swish(x: np.ndarray) -> np.ndarray:
    return x / (1.0 + np.exp(-x))


@dataclasses.dataclass(frozen=True)
class MLPPolicy:
    """A deterministic MLP policy over a batch of observations (rows), in float64 numpy."""

    kernels: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    mean: np.ndarray
    std: np.ndarray
    action_scale_m: float
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def action_size(self) -> int:
        return self.kernels[-1].shape[1] // 2

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        hidden = (np.asarray(obs, np.float64) - self.mean) / self.std
        for i, (kernel, bias) in enumerate(zip(self.kernels, self.biases, strict=True)):
            hidden = hidden @ kernel + bias
            if i < len(self.kernels) - 1:
                hidden = swish(hidden)
        return self.action_scale_m * np.tanh(hidden[..., : self.action_size])


def save_mlp_policy(path: str | Path, policy: MLPPolicy, interface: dict[str, Any]) -> None:
    """Write atomically, as `hopper_mjx.policy.save_policy` does."""
    layers = {f"kernel_{i}": np.asarray(k, np.float32) for i, k in enumerate(policy.kernels)}
    layers |= {f"bias_{i}": np.asarray(b, np.float32) for i, b in enumerate(policy.biases)}
    with files.atomic_path(path) as tmp:
        np.savez(
            tmp,
            kind=np.array(KIND),
            layers=np.int64(len(policy.kernels)),
            mean=np.asarray(policy.mean, np.float32),
            std=np.asarray(policy.std, np.float32),
            action_scale_m=np.float64(policy.action_scale_m),
            config=np.array(json.dumps(policy.config)),
            info=np.array(json.dumps(policy.info)),
            interface=np.array(json.dumps(interface)),
            hopper_mjx_version=np.array(__version__),
            **layers,
        )


def load_mlp_policy(path: str | Path) -> MLPPolicy:
    path = Path(path)
    fields = read_fields(path)
    if str(fields.get("kind", "")) != KIND:
        raise PolicyFileError(f"{path}: not an MLP policy file (hopper_mjx.policy reads linear ones)")
    count = int(fields["layers"])
    kernels = tuple(fields[f"kernel_{i}"].astype(np.float64) for i in range(count))
    biases = tuple(fields[f"bias_{i}"].astype(np.float64) for i in range(count))
    return MLPPolicy(
        kernels,
        biases,
        fields["mean"].astype(np.float64),
        fields["std"].astype(np.float64),
        float(fields["action_scale_m"]),
        json.loads(str(fields["config"])),
        json.loads(str(fields["info"])),
    )
