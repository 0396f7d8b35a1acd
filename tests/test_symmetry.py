"""The D4 symmetry that the README credits for the result: a group of maps, a projection onto the
policies that respect it, whitening that commutes with it, and policies that stay symmetric."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest

from hopper_mjx.env import EnvParams, HopperPhysics
from hopper_mjx.policy import LinearPolicy, load_policy
from hopper_mjx.symmetry import equivariant_projection, representations, symmetric_statistics

SHIPPED = Path(__file__).parent.parent / "policies" / "paper.npz"


@pytest.fixture(scope="module")
def task() -> HopperPhysics:
    return HopperPhysics(EnvParams())


@pytest.fixture(scope="module")
def maps(task) -> tuple[np.ndarray, np.ndarray]:
    return representations(task)


def _equivariance_error(weights: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
    """max over g of |W P_g - Q_g W|."""
    return float(np.abs(np.einsum("ab,gbc->gac", weights, p) - np.einsum("gab,bc->gac", q, weights)).max())


def test_the_maps_are_a_group_of_orthogonal_observation_maps_and_cable_permutations(maps) -> None:
    p, q = maps
    assert p.shape == (8, 44, 44) and q.shape == (8, 8, 8)
    for g in range(8):
        np.testing.assert_allclose(p[g] @ p[g].T, np.eye(44), atol=1e-12)
        assert set(np.unique(q[g])) == {0.0, 1.0} and (q[g].sum(0) == 1).all() and (q[g].sum(1) == 1).all()
    identity = [g for g in range(8) if np.array_equal(p[g], np.eye(44))]
    assert len(identity) == 1 and np.array_equal(q[identity[0]], np.eye(8))
    for g in range(8):  # closed under composition, with the same product on actions
        for h in range(8):
            k = [i for i in range(8) if np.allclose(p[i], p[g] @ p[h])]
            assert len(k) == 1 and np.array_equal(q[k[0]], q[g] @ q[h])


def test_symmetrised_statistics_come_back_bit_for_bit_when_already_symmetric(task) -> None:
    """A policy file's statistics, read back by `start_from`, are symmetrised again: an orbit average
    summed in float32 in any order could move them by an ulp (it did, 352 values in 50 draws, before
    the sum went pairwise)."""
    symmetrize = jax.jit(symmetric_statistics(task))
    for k in range(20):
        keys = jax.random.split(jax.random.PRNGKey(k), 2)
        mean = jax.random.normal(keys[0], (44,)) * 10.0 ** (k % 5 - 2)
        var = jax.random.uniform(keys[1], (44,), minval=0.1, maxval=2.0)
        once = symmetrize(mean, var)
        for again, before in zip(symmetrize(*once), once, strict=True):
            np.testing.assert_array_equal(np.asarray(again), np.asarray(before))


def test_projection_gives_equivariant_weights_and_is_idempotent(task, maps) -> None:
    p, q = maps
    project = equivariant_projection(task)
    raw = np.asarray(jax.random.normal(jax.random.PRNGKey(0), (3, 8, 44)))
    projected = np.asarray(project(raw))
    assert _equivariance_error(raw[0], p, q) > 0.5  # a random W is far from symmetric
    for w in projected:
        assert _equivariance_error(w, p, q) < 1e-5
    # Bit for bit: a direction or W that is already symmetric comes back unchanged.
    np.testing.assert_array_equal(np.asarray(project(projected)), projected)
    # An orthogonal projection: what it removes is orthogonal to what it keeps.
    assert abs(float(np.sum((raw - projected) * projected))) < 1e-3 * float(np.sum(projected**2))


def test_symmetrised_whitening_keeps_a_projected_policy_equivariant(task, maps) -> None:
    """With the group-averaged mean and variance, policy(P_g x) = Q_g policy(x) for every g and any x:
    whitening commutes with the symmetry, so the policy acts as the symmetric W says."""
    p, q = maps
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    mean = np.asarray(jax.random.normal(keys[0], (44,)))
    var = np.asarray(jax.random.uniform(keys[1], (44,), minval=0.1, maxval=2.0))
    mean_s, var_s = (np.asarray(x) for x in symmetric_statistics(task)(mean, var))
    for g in range(8):
        np.testing.assert_allclose(p[g] @ mean_s, mean_s, atol=1e-5)
        np.testing.assert_allclose(np.abs(p[g]) @ var_s, var_s, atol=1e-5)
    weights = np.asarray(equivariant_projection(task)(jax.random.normal(keys[2], (8, 44))))
    policy = LinearPolicy(weights, mean_s, np.sqrt(var_s), 0.01)
    x = np.asarray(jax.random.normal(keys[3], (44,)))
    for g in range(8):
        np.testing.assert_allclose(policy(p[g] @ x), q[g] @ np.asarray(policy(x)), atol=1e-6)
    unsymmetric = LinearPolicy(weights, mean, np.sqrt(var), 0.01)
    errors = [np.abs(unsymmetric(p[g] @ x) - q[g] @ np.asarray(unsymmetric(x))).max() for g in range(8)]
    assert max(errors) > 1e-3  # raw statistics would break it


def test_the_shipped_policy_is_still_symmetric_after_50_updates(task, maps) -> None:
    """ARS never re-projects W; its updates are sums of projected directions, so W must stay in the
    symmetric subspace up to float32 rounding after a whole run."""
    p, q = maps
    policy, _ = load_policy(SHIPPED)
    weights = np.asarray(policy.weights, np.float64)
    assert _equivariance_error(weights, p, q) < 1e-5 * np.abs(weights).max()
    np.testing.assert_allclose(
        p @ np.asarray(policy.mean, np.float64), np.tile(policy.mean, (8, 1)), atol=1e-5
    )
