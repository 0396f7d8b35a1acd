"""MLP policy files (PPO's): what is saved is what acts, and the two kinds of policy file are told apart."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hopper_mjx.mlp_policy import MLPPolicy, load_mlp_policy, save_mlp_policy
from hopper_mjx.policy import PolicyFileError

PAPER_POLICY = Path(__file__).resolve().parent.parent / "policies" / "paper.npz"


def _policy() -> MLPPolicy:
    rng = np.random.default_rng(0)
    shapes = ((44, 16), (16, 16), (16, 16), (16, 16))  # the last layer: 8 means and 8 scales
    kernels = tuple(rng.normal(0, 0.3, shape).astype(np.float32) for shape in shapes)
    biases = tuple(rng.normal(0, 0.1, k.shape[1]).astype(np.float32) for k in kernels)
    mean, std = rng.normal(0, 1, 44).astype(np.float32), rng.uniform(0.5, 2, 44).astype(np.float32)
    return MLPPolicy(kernels, biases, mean, std, 0.04, {"env": {"drop_height": 1.0}}, {"seed": 3})


def test_a_saved_policy_acts_as_the_formula_says(tmp_path: Path) -> None:
    policy = _policy()
    save_mlp_policy(tmp_path / "p.npz", policy, {"policy": "mlp"})
    loaded = load_mlp_policy(tmp_path / "p.npz")
    obs = np.random.default_rng(1).normal(0, 1, (5, 44))
    hidden = (obs - policy.mean) / policy.std
    for i, (k, b) in enumerate(zip(policy.kernels, policy.biases, strict=True)):
        hidden = hidden @ k + b
        if i < len(policy.kernels) - 1:
            hidden = hidden * (1.0 / (1.0 + np.exp(-hidden)))
    expected = 0.04 * np.tanh(hidden[:, :8])
    np.testing.assert_allclose(loaded(obs), expected, rtol=1e-12)
    assert loaded(obs).shape == (5, 8) and np.all(np.abs(loaded(obs)) <= 0.04)
    assert loaded.config == policy.config and loaded.info == policy.info


def test_a_linear_policy_file_is_not_read_as_an_mlp() -> None:
    with pytest.raises(PolicyFileError, match="not an MLP policy file"):
        load_mlp_policy(PAPER_POLICY)
    with pytest.raises(PolicyFileError, match="no such policy file"):
        load_mlp_policy(PAPER_POLICY.with_name("missing.npz"))
