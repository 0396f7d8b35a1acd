"""ARS itself: the update rule finds a known optimum, and the running normaliser is exact."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from hopper_mjx.ars import ARS, Normalizer, ascent_direction
from hopper_mjx.config import ARSConfig, PolicyConfig
from hopper_mjx.env import OBS_SIZE, EnvParams, HopperEnv
from hopper_mjx.rollout import device_mesh
from hopper_mjx.tasks import TaskParams
from hopper_mjx.warm_start import Start


def test_ars_update_reaches_known_optimum_of_quadratic():
    """On r(W) = -|W - W*|^2 (optimum W*), the ARS step with top-b selection and reward-std scaling,
    applied through optax SGD as in training, brings W from 0 to within 5% of W*."""
    rng = np.random.default_rng(0)
    w_star = jnp.asarray(rng.normal(size=(3, 5)), jnp.float32)
    weights = jnp.zeros_like(w_star)
    opt = optax.sgd(0.05)
    opt_state = opt.init(weights)
    n, top, nu = 16, 8, 0.05

    @jax.jit
    def step(weights, opt_state, key):
        deltas = jax.random.normal(key, (n, *weights.shape))
        reward = jax.vmap(lambda w: -jnp.sum((w - w_star) ** 2))
        ascent, _ = ascent_direction(
            deltas, reward(weights + nu * deltas), reward(weights - nu * deltas), top
        )
        updates, opt_state = opt.update(-ascent, opt_state, weights)
        return optax.apply_updates(weights, updates), opt_state

    start_error = float(jnp.linalg.norm(weights - w_star))
    for key in jax.random.split(jax.random.PRNGKey(0), 400):
        weights, opt_state = step(weights, opt_state, key)
    error = float(jnp.linalg.norm(weights - w_star))
    assert error < 0.05 * start_error, (start_error, error)


def test_top_b_uses_only_the_best_directions():
    """Directions outside the top b by max(r+, r-) contribute nothing to the step."""
    deltas = jnp.eye(4)
    r_plus = jnp.array([10.0, 0.0, 3.0, 0.0])
    r_minus = jnp.array([0.0, 0.0, 0.0, 9.0])
    ascent, sigma = ascent_direction(deltas, r_plus, r_minus, top=2)
    assert float(sigma) > 0
    np.testing.assert_allclose(np.asarray(ascent)[[1, 2]], 0.0)
    assert float(ascent[0]) > 0 and float(ascent[3]) < 0


def test_ars_step_is_the_papers_formula_on_a_hand_worked_case():
    """Top 2 of 4 by max(r+, r-) are directions 0 (10) and 3 (9); sigma is the population std of the
    4 returns they used, [10, 0, 0, 9]: sqrt(90.75 / 4) = 4.76314; the step divides by b = 2, not
    2b: (10 e0 - 9 e3) / (2 sigma)."""
    ascent, sigma = ascent_direction(
        jnp.eye(4), jnp.array([10.0, 0.0, 3.0, 0.0]), jnp.array([0.0, 0.0, 0.0, 9.0]), top=2
    )
    assert abs(float(sigma) - np.sqrt(90.75 / 4)) < 1e-5
    np.testing.assert_allclose(ascent, [10 / (2 * 4.763139), 0.0, 0.0, -9 / (2 * 4.763139)], rtol=1e-5)


def test_grouped_ranking_keeps_the_best_of_every_group():
    """With groups of 4 directions (each group under its own conditions), top 4 of 8 keeps the best 2
    of each group: 1 and 2 in the first, although 7 (score 8) beats both globally."""
    r_plus = jnp.array([1.0, 5.0, 3.0, 0.0, 9.0, 9.0, 2.0, 8.0])
    r_minus = jnp.zeros(8)
    grouped, sigma = ascent_direction(jnp.eye(8), r_plus, r_minus, top=4, group=4)
    kept = np.flatnonzero(np.asarray(grouped))
    assert kept.tolist() == [1, 2, 4, 5]
    np.testing.assert_allclose(np.asarray(grouped)[kept] * 4 * float(sigma), [5.0, 3.0, 9.0, 9.0], rtol=1e-5)
    plain, _ = ascent_direction(jnp.eye(8), r_plus, r_minus, top=4)
    assert np.flatnonzero(np.asarray(plain)).tolist() == [1, 4, 5, 7]


def test_std_within_groups_ignores_what_the_groups_conditions_add_to_every_return():
    """Two groups of 4 whose returns differ only by 1000 (group 2 met a later push): top 2 of each are
    directions 1, 2 and 5, 6, and the returns used, [5, 3, 0, 0] in each group around its mean 2, have
    std sqrt(18 / 4). The std of all returns is about 500: the paper's step is 200 times shorter."""
    r_plus = jnp.array([1.0, 5.0, 3.0, 0.0, 1001.0, 1005.0, 1003.0, 1000.0])
    r_minus = jnp.array([0.0] * 4 + [1000.0] * 4)
    within, sigma = ascent_direction(jnp.eye(8), r_plus, r_minus, top=4, group=4, std_within_groups=True)
    assert abs(float(sigma) - np.sqrt(18 / 4)) < 1e-5
    expected = np.array([0, 5, 3, 0, 0, 5, 3, 0]) / (4 * np.sqrt(18 / 4))
    np.testing.assert_allclose(within, expected, rtol=1e-5)
    plain, plain_sigma = ascent_direction(jnp.eye(8), r_plus, r_minus, top=4, group=4)
    assert 490 < float(plain_sigma) < 510
    np.testing.assert_allclose(plain * float(plain_sigma), within * float(sigma), rtol=1e-5)
    # Groups with equal mean returns: both stds are the same.
    level = jnp.concatenate([r_plus[:4], r_plus[:4]]), jnp.zeros(8)
    same, same_sigma = ascent_direction(jnp.eye(8), *level, top=4, group=4, std_within_groups=True)
    both, both_sigma = ascent_direction(jnp.eye(8), *level, top=4, group=4)
    assert abs(float(same_sigma) - float(both_sigma)) < 1e-5
    np.testing.assert_allclose(same, both, rtol=1e-6)


def test_normalizer_from_centred_sums_matches_numpy():
    """What an iteration hands the normaliser (count, sums of x - mean and (x - mean)^2 around its
    current mean, in float32) gives the mean and variance numpy computes over every sample in float64."""
    rng = np.random.default_rng(2)
    batches = [rng.normal(loc=[0.1, 5.0, -300.0], scale=[1e-3, 2.0, 40.0], size=(m, 3)) for m in (7, 400, 90)]
    norm = Normalizer.create(3)
    for b in batches:
        centred = b - np.asarray(norm.mean, np.float64)
        norm = norm.merge_centred(
            jnp.asarray(len(b), jnp.float32),
            jnp.asarray(centred.sum(0), jnp.float32),
            jnp.asarray((centred**2).sum(0), jnp.float32),
        )
    every = np.concatenate(batches)
    np.testing.assert_allclose(norm.mean, every.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(norm.var, every.var(0), rtol=2e-3)
    assert float(norm.count) == len(every)


def test_normalizer_merge_matches_numpy_over_batches():
    """Merging batch statistics equals the mean and variance of all samples at once."""
    rng = np.random.default_rng(1)
    batches = [rng.normal(loc=3.0, scale=2.0, size=(m, 4)) for m in (5, 50, 1)]
    norm = Normalizer.create(4)
    for b in batches:
        mean = b.mean(0)
        norm = norm.merge(
            jnp.asarray(len(b), jnp.float32), jnp.asarray(mean), jnp.asarray(((b - mean) ** 2).sum(0))
        )
    every = np.concatenate(batches)
    np.testing.assert_allclose(norm.mean, every.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.var, every.var(0), rtol=1e-4)
    assert float(norm.count) == len(every)


def test_noise_decay_perturbs_by_the_noise_of_the_iteration():
    """`noise_std_end` 0.02 over `noise_decay` [10, 20] from 0.1: the + and - rollouts' weights are
    W +- 0.1 delta up to iteration 10, +- 0.06 delta at 20, +- 0.02 delta from 30 on; without an end,
    0.1 throughout."""
    env = HopperEnv(EnvParams(horizon_steps=100))
    cfg = ARSConfig(num_directions=4, top_directions=2, noise_std_end=0.02, noise_decay=(10, 20))
    ars = ARS(env, cfg, device_mesh(1))
    state = ars.init(0)
    state = dataclasses.replace(state, weights=state.weights + 0.5)
    perturbations = jax.jit(ars.perturbations)
    for iteration, noise in [(0, 0.1), (10, 0.1), (20, 0.06), (30, 0.02), (500, 0.02)]:
        at = dataclasses.replace(state, iteration=jnp.asarray(iteration, jnp.int32))
        _, deltas, weights, _, _ = perturbations(at)
        np.testing.assert_allclose(weights[:4] - at.weights, noise * deltas, atol=1e-6)
        np.testing.assert_allclose(weights[4:] - at.weights, -noise * deltas, atol=1e-6)
    constant = ARS(env, ARSConfig(num_directions=4, top_directions=2), device_mesh(1))
    late = dataclasses.replace(constant.init(0), iteration=jnp.asarray(500, jnp.int32))
    _, deltas, weights, _, _ = jax.jit(constant.perturbations)(late)
    np.testing.assert_allclose(weights[:4], 0.1 * deltas, atol=1e-6)


def test_weights_on_inputs_the_task_never_gives_stay_zero_and_change_nothing_else():
    """A hop task that only hops in place (`distance_m` [0, 0]): ARS zeroes W's columns on the
    displacement command, in the start and in every search direction, and nothing else changes: the
    other entries of the directions are the same draws, and the perturbed policies' returns are the
    same bit for bit with or without those weights (the inputs read zero in every rollout), so the
    update of every other weight is too (`HopTask.unexercised`)."""
    hop = TaskParams(name="hop", apex_m=(0.01, 0.03), settle_s=0.0, phase_hz=4.0)
    env = HopperEnv(EnvParams(horizon_steps=400, drop_height=0.05, task=hop))
    cfg, policy = ARSConfig(num_directions=4, top_directions=2), PolicyConfig(symmetric=True)
    size = env.observation_size
    rng = np.random.default_rng(0)
    start = Start(3.0 * rng.standard_normal((8, size)), np.zeros(size), np.ones(size), 1.0)
    idle = [OBS_SIZE + k for k in env.task.unexercised()]
    kept = [i for i in range(size) if i not in idle]
    assert [env.interface()["observation"]["order"][i] for i in idle] == ["command_dx_m", "command_dy_m"]
    frozen = ARS(env, cfg, device_mesh(1), policy=policy)
    free = ARS(env, cfg, device_mesh(1), policy=policy)
    free.exercised = None
    state = frozen.init(0, start)
    assert np.all(np.asarray(state.weights)[:, idle] == 0.0)
    np.testing.assert_array_equal(
        np.asarray(state.weights)[:, kept], start.weights[:, kept].astype(np.float32)
    )
    unfrozen = dataclasses.replace(state, weights=jnp.asarray(start.weights, jnp.float32))
    _, deltas, weights, rngs, conditions = jax.jit(frozen.perturbations)(state)
    _, free_deltas, free_weights, _, _ = jax.jit(free.perturbations)(unfrozen)
    assert np.all(np.asarray(deltas)[..., idle] == 0.0) and np.all(np.asarray(free_deltas)[..., idle] != 0.0)
    np.testing.assert_array_equal(np.asarray(deltas)[..., kept], np.asarray(free_deltas)[..., kept])
    rollouts = jax.jit(frozen.rollouts)
    returns = np.asarray(rollouts(state.normalizer, weights, rngs, conditions).returns)
    free_returns = np.asarray(rollouts(state.normalizer, free_weights, rngs, conditions).returns)
    np.testing.assert_array_equal(returns, free_returns)
    assert np.ptp(returns) > 0.0  # the directions differ where it counts
