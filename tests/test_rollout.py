"""The compacting episode loop against a plain one that steps every row to the end.

A batch whose episodes end at very different times (drop heights from 2 cm to 1 m, a third of the rows
acting with random gains, some reaching the horizon): compaction must give the same episodes (lengths,
fault flags, the states counted), the same observation sums up to float32 rounding, and compute only
the steps of live episodes, each rounded up to whole chunks, and of the finished rows that fill a pass's
last group.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hopper_mjx.conditions import Conditions
from hopper_mjx.env import EnvParams, HopperEnv
from hopper_mjx.rollout import GROUP_STEP_US, device_mesh, group_plan, simulate, stepped_rows

ROWS, HORIZON, CHUNK = 9, 600, 50


@pytest.fixture(scope="module")
def batch():
    env = HopperEnv(EnvParams(horizon_steps=HORIZON, action_meaning="change"))
    gains = 0.02 * jax.random.normal(jax.random.PRNGKey(3), (ROWS, env.action_size, env.observation_size))
    gains = gains * (jnp.arange(ROWS) % 3 == 0)[:, None, None]
    rngs = jax.random.split(jax.random.PRNGKey(1), ROWS)
    heights = jnp.linspace(0.02, 1.0, ROWS)
    centre = jnp.full(env.observation_size, 0.01)
    return env, gains, rngs, heights, centre


def _policy(p: jax.Array, state) -> jax.Array:
    return p @ state.obs


@pytest.mark.slow  # a plain and a grouped rollout compiled: about 80 s cold on 2 cores
def test_compaction_keeps_every_episode_and_steps_only_groups_of_live_rows(batch):
    env, gains, rngs, heights, centre = batch

    def plain(p, r, h):
        def step(s, _):
            s = jax.vmap(lambda pi, si: env.step(si, _policy(pi, si)))(p, s)
            return s, (s.obs, s.done)

        s0 = jax.vmap(lambda ri, hi: env.reset(ri, Conditions.nominal(hi)))(r, h)
        return jax.lax.scan(step, s0, None, length=HORIZON)

    final, (obs, done) = jax.device_get(jax.jit(plain)(gains, rngs, heights))
    out = jax.device_get(
        jax.jit(lambda p, r, c: simulate(device_mesh(1), env, _policy, p, r, c, centre, HORIZON, CHUNK))(
            gains, rngs, Conditions.grid(1.0, ROWS, drop_height=heights)
        )
    )
    lengths = np.asarray(final.steps)
    assert lengths.max() == HORIZON and lengths.min() < HORIZON / 4  # the spread the test is about
    np.testing.assert_array_equal(out.length_steps, lengths)
    np.testing.assert_array_equal(out.diverged, final.diverged)

    use = ~np.asarray(done)  # (row, step): the states an episode visited while upright
    centred = np.asarray(obs, np.float64) - np.asarray(centre, np.float64)
    assert int(out.obs_count) == use.sum()
    np.testing.assert_allclose(out.obs_sum, (centred * use[..., None]).sum((0, 1)), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(out.obs_sumsq, (centred**2 * use[..., None]).sum((0, 1)), rtol=1e-4)

    # The loop passes each episode was live at: a fall ends one step after the last upright one. Each
    # pass steps its live rows in groups, the last one filled with finished rows.
    chunks = -(-(lengths + (lengths < HORIZON)) // CHUNK)
    sizes, plan = group_plan(ROWS)
    live = [int((chunks > k).sum()) for k in range(chunks.max())]
    stepped = [int(plan[n] @ sizes) for n in live]
    assert all(n <= rows < n + sizes[0] for n, rows in zip(live, stepped, strict=True))
    assert sum(stepped) < 2 * chunks.sum()  # finished rows fill groups, they do not double the work
    assert int(out.computed_steps.sum()) == sum(stepped) * CHUNK * env.action_repeat


def _covers(sizes: tuple[int, ...], rows: int):
    """Every combination of group counts holding at most `rows` rows (brute force)."""
    if not sizes:
        yield ()
        return
    for count in range(rows // sizes[0] + 1):
        for rest in _covers(sizes[1:], rows - count * sizes[0]):
            yield (count, *rest)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 9, 16, 20, 32, 40])
def test_group_plan_is_the_cheapest_cover_of_the_live_rows(n):
    sizes, plan = group_plan(n)
    rows = stepped_rows(n)
    assert sizes[0] <= 16 and rows % sizes[0] == 0 and n <= rows < n + sizes[0]
    per_group, per_row = GROUP_STEP_US
    covers = [(np.array(c), np.array(c) @ sizes) for c in _covers(sizes, rows)]
    for live in range(rows + 1):
        counts = plan[live]
        held = counts @ sizes
        assert live <= held <= rows
        cost = counts.sum() * per_group + held * per_row
        best = min(c.sum() * per_group + h * per_row for c, h in covers if h >= live)
        assert cost == pytest.approx(best)
