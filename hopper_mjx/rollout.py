"""Batched episodes that stop when every episode has ended, split over JAX devices.

Shared by ARS training (2N perturbed policies per iteration) and evaluation (one policy, many seeded
starts): both are "a batch of (policy parameters, start seed, conditions) rows, simulated together",
the conditions (`hopper_mjx.conditions`) being each episode's drop height, hold, push, parameter
scales, sensor noise and latency.
`record` runs the same batches while keeping a reduced-rate trace of each episode.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hopper_mjx.conditions import Conditions
from hopper_mjx.env import HopperEnv, State
from hopper_mjx.pairwise import pairwise_sum
from hopper_mjx.policy import LinearPolicy

Policy = Callable[[jax.Array, State], jax.Array]
"""(per-row parameters, env state) -> action."""


GROUP_SIZES = (16, 8, 2)
"""Batch sizes the live episodes are stepped in, largest first (`group_plan`). A GPU wants its own
ladder, e.g. (1024, 64, 4). Each size is one more compiled copy of the step in every jitted rollout."""

GROUP_STEP_US = (130.0, 25.0)
"""What one control step of a group of r rows costs on this CPU, in microseconds: (per group, per
row), the fastest of 9 rotations of 100-step scans of one vmapped `HopperEnv.step` on one core, rows
standing under a trained policy and the rollout solver (what the end of a late iteration steps):
126 us for 1 row, 174 for 2, 207 for 4, 324 for 8, 511 for 16; the medians were 174, 243, 301,
448 and 807. XLA's per-operation overhead makes small groups cost almost as much as larger ones.
`group_plan` covers the live rows at the least cost by this model."""


def group_sizes(n: int) -> tuple[int, ...]:
    """The group sizes that step a batch of `n` rows: the GROUP_SIZES smaller than the batch, led by
    the batch itself where it is smaller than the largest (an evaluation's 5 rows a device run as
    one group of 5, not three of 2)."""
    top = min(max(n, 1), GROUP_SIZES[0])
    return (top, *(s for s in GROUP_SIZES if s < top))


def stepped_rows(n: int) -> int:
    """A batch of `n` rows padded with finished rows to a multiple of its largest group."""
    return pad_to(n, group_sizes(n)[0])


def stepped_batch(n: int, devices: int) -> int:
    """The rows `simulate` steps for a batch of `n` over `devices`: padded to a multiple of the device
    count, then each device's share to whole groups (`stepped_rows`)."""
    return devices * stepped_rows(pad_to(n, devices) // devices)


@functools.cache
def group_plan(n: int) -> tuple[tuple[int, ...], np.ndarray]:
    """(sizes, counts): for a batch of `n` rows, `counts[live]` is how many groups of each of `sizes`
    (`group_sizes(n)`) step `live` rows laid out first in the batch. Of the combinations of groups
    that hold at least `live` rows and at most `stepped_rows(n)`, the cheapest by GROUP_STEP_US (the
    fewest rows where two cost the same): 10 live rows run as 8 + 2 rather than 16, 7 as one group of
    8 (and one finished row, which `HopperEnv.step` leaves as it is) rather than 2 + 2 + 2 + 2."""
    sizes, rows = group_sizes(n), stepped_rows(n)
    per_group, per_row = GROUP_STEP_US
    exact: dict[int, tuple[float, tuple[int, ...]]] = {0: (0.0, (0,) * len(sizes))}
    for total in range(1, rows + 1):  # the cheapest groups holding exactly `total` rows
        options = []
        for i, size in enumerate(sizes):
            if total - size in exact:
                cost, counts = exact[total - size]
                grown = list(counts)
                grown[i] += 1
                options.append((cost + per_group + per_row * size, tuple(grown)))
        if options:
            exact[total] = min(options)
    counts = np.zeros((rows + 1, len(sizes)), np.int32)
    for live in range(rows + 1):
        total = min((t for t in exact if t >= live), key=lambda t: (exact[t][0], t))
        counts[live] = exact[total][1]
    return sizes, counts


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class RolloutStats:
    """Per-rollout lengths in simulation steps, returns (the task's rewards summed: for standing, +1
    per upright step, so the length) and numerical-fault flags, the simulation steps each device
    computed (the rows it stepped, in whole loops of chunk steps: live episodes and the finished rows
    that fill their last group), and the statistics of the states visited: per rollout from
    `rollout`, summed over the batch by `simulate`."""

    length_steps: jax.Array
    returns: jax.Array
    diverged: jax.Array
    computed_steps: jax.Array
    obs_count: jax.Array
    obs_sum: jax.Array
    obs_sumsq: jax.Array


def _run(
    env: HopperEnv,
    policy: Policy,
    params,
    state0: State,
    stats_centre: jax.Array,
    loop_steps: int,
    max_loops: int,
    probe: Callable[[State], Any] | None = None,
) -> tuple[State, tuple[jax.Array, jax.Array, jax.Array], jax.Array, Any]:
    """The one episode loop behind `rollout` and `record`: (final states, per-row observation count /
    sum / sum of squares around `stats_centre` / return, steps computed, probe records or None).

    Each pass of a `lax.while_loop` first sorts the rows so the live ones come first (compaction), then
    steps those, `loop_steps` control steps at a time, in groups (`group_plan`: 21 live rows run as
    16 + 8, the last 3 rows of that 8 finished ones), and stops once every row has
    ended or after `max_loops` passes. A finished row in a group is left as it is by `HopperEnv.step`,
    so it costs time but changes nothing; computed steps count every row stepped. The batch is padded
    with finished rows to a multiple of the largest group. Sums skip done and non-finite states.
    `probe(state)` (one row) is stored for every row at the start and after each pass, in the rows'
    original order: records of shape (row, max_loops + 1, ...); a row that has ended repeats its final
    state, and passes after the last live row ended stay zero.
    """
    n = state0.steps.shape[0]
    (sizes, plan), padded = group_plan(n), stepped_rows(n)
    params, state0 = _pad_rows((params, state0), padded)
    state0 = dataclasses.replace(state0, done=state0.done | (jnp.arange(padded) >= n))
    step = jax.vmap(lambda p, s: env.traced_step(s, policy(p, s)))

    def advance(p, state, acc):
        def one(carry, _):
            state, (count, total, total_sq, returns) = carry
            state = step(p, state)
            centred = state.obs - stats_centre
            use = (~state.done)[:, None] & jnp.all(jnp.isfinite(centred), axis=1, keepdims=True)
            centred = jnp.where(use, centred, 0.0)
            acc = (count + use[:, 0], total + centred, total_sq + centred**2, returns + state.reward)
            return (state, acc), None

        (state, acc), _ = jax.lax.scan(one, (state, acc), None, length=loop_steps)
        return state, acc

    def step_live(p, state, acc, live):
        start = jnp.zeros((), jnp.int32)
        counts = jnp.asarray(plan)[live]
        for i, size in enumerate(sizes):

            def group(g, carry, size=size, start=start):
                state, acc = carry
                at = start + g * size
                part = jax.tree_util.tree_map(
                    lambda x: jax.lax.dynamic_slice_in_dim(x, at, size), (p, state, acc)
                )
                stepped = advance(*part)
                return jax.tree_util.tree_map(
                    lambda x, y: jax.lax.dynamic_update_slice_in_dim(x, y, at, 0),
                    (state, acc),
                    stepped,
                )

            state, acc = jax.lax.fori_loop(0, counts[i], group, (state, acc))
            start = start + counts[i] * size
        return state, acc, start

    def records_at(buf, i, rows, state):
        if probe is None:
            return buf
        return jax.tree_util.tree_map(lambda b, x: b.at[rows, i].set(x), buf, jax.vmap(probe)(state))

    def cond(loop):
        i, _, _, state, *_ = loop
        return (i < max_loops) & jnp.any(~state.done)

    def body(loop):
        i, rows, p, state, acc, computed, buf = loop
        # Live rows first, then finished ones (the fillers of a last group), then diverged ones, whose
        # non-finite state would hold a group's solver loop to its iteration limit.
        order = jnp.argsort(state.done.astype(jnp.int32) + state.diverged, stable=True)
        rows, p, state, acc = jax.tree_util.tree_map(lambda x: x[order], (rows, p, state, acc))
        live = jnp.sum(~state.done, dtype=jnp.int32)
        state, acc, stepped = step_live(p, state, acc, live)
        computed = computed + stepped * loop_steps * env.action_repeat
        return i + 1, rows, p, state, acc, computed, records_at(buf, i + 1, rows, state)

    zeros = jnp.zeros((padded, env.observation_size))
    buf0 = None
    if probe is not None:
        first = jax.vmap(probe)(state0)
        buf0 = jax.tree_util.tree_map(
            lambda x: jnp.zeros((padded, max_loops + 1, *x.shape[1:]), x.dtype).at[:, 0].set(x), first
        )
    acc0 = (jnp.zeros(padded), zeros, zeros, jnp.zeros(padded))
    loop0 = (jnp.zeros((), jnp.int32), jnp.arange(padded), params, state0, acc0)
    _, rows, _, state, acc, computed, buf = jax.lax.while_loop(
        cond, body, (*loop0, jnp.zeros((), jnp.int32), buf0)
    )
    original = jnp.argsort(rows)[:n]
    state, acc = jax.tree_util.tree_map(lambda x: x[original], (state, acc))
    buf = jax.tree_util.tree_map(lambda x: x[:n], buf)
    return state, acc, computed, buf


def rollout(
    env: HopperEnv,
    policy: Policy,
    params,
    rngs: jax.Array,
    conditions: Conditions,
    valid: jax.Array,
    stats_centre: jax.Array,
    max_control_steps: int,
    chunk: int,
) -> RolloutStats:
    """Simulate a batch of episodes (one per row of `params`/`rngs`/`conditions`) until all have
    ended, `chunk` control steps per pass of `_run`'s loop, so a batch whose episodes all fall at 0.5 s
    costs 0.5 s of simulation. Rows with `valid` False (padding) start as done: they add no
    statistics. Observation sums are taken around `stats_centre` (the current running mean) to keep
    float32 sums of squares accurate.
    """
    state0 = _start(env, rngs, conditions, valid)
    loops = max_control_steps // chunk
    state, (count, total, total_sq, returns), computed, _ = _run(
        env, policy, params, state0, stats_centre, chunk, loops
    )
    return RolloutStats(
        length_steps=state.steps,
        returns=returns,
        diverged=state.diverged,
        computed_steps=computed[None],
        obs_count=count,
        obs_sum=total,
        obs_sumsq=total_sq,
    )


def _start(env: HopperEnv, rngs: jax.Array, conditions: Conditions, valid: jax.Array) -> State:
    """The batch's start states; rows with `valid` False start as done."""
    state0 = jax.vmap(env.reset)(rngs, conditions)
    return dataclasses.replace(state0, done=~valid)


def pad_to(n: int, multiple: int) -> int:
    return -(-n // multiple) * multiple


def control_steps(horizon_steps: int, period: int, chunk: int) -> int:
    """Control steps of `period` simulation steps that cover `horizon_steps`, rounded up to whole
    chunks: a rollout's longest loop (config validation sizes its int32 sums by it)."""
    return pad_to(-(-horizon_steps // period), chunk)


def _pad_rows(tree, padded: int):
    """Every leaf's rows repeated from the last up to `padded` rows, so the batch splits evenly over
    devices or into whole groups."""
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - x.shape[0], axis=0)]), tree
    )


def simulate(
    mesh: Mesh,
    env: HopperEnv,
    policy: Policy,
    params,
    rngs: jax.Array,
    conditions: Conditions,
    stats_centre: jax.Array,
    max_control_steps: int,
    chunk: int,
) -> RolloutStats:
    """`rollout` with the batch padded to a multiple of the device count and split over the mesh.

    Each device runs its own while-loop, so it stops as soon as its own episodes have ended. Padding
    rows are excluded from everything. The observation statistics are kept per rollout and summed over
    the gathered batch in one fixed order, so that the layout does not change how they are added up
    (what is left is float32 rounding of the physics itself, which XLA vectorises per batch size).
    """
    n = rngs.shape[0]
    padded = pad_to(n, mesh.devices.size)

    def local(p, r, c, v, centre):
        return rollout(env, policy, p, r, c, v, centre, max_control_steps, chunk)

    batch, replicated = PartitionSpec(mesh.axis_names[0]), PartitionSpec()
    sharded = jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(batch, batch, batch, batch, replicated),
        out_specs=batch,
        check_vma=False,  # MJX internals build scan carries that vma typing cannot follow
    )
    valid = jnp.arange(padded) < n
    out = sharded(*_pad_rows((params, rngs, conditions), padded), valid, stats_centre)
    gathered = jax.lax.with_sharding_constraint(
        (out.obs_count[:n], out.obs_sum[:n], out.obs_sumsq[:n]), NamedSharding(mesh, replicated)
    )
    count, total, total_sq = (pairwise_sum(x) for x in gathered)
    return dataclasses.replace(
        out,
        length_steps=out.length_steps[:n],
        returns=out.returns[:n],
        diverged=out.diverged[:n],
        obs_count=count,
        obs_sum=total,
        obs_sumsq=total_sq,
    )


def record(
    mesh: Mesh,
    env: HopperEnv,
    policy: Policy,
    params,
    rngs: jax.Array,
    conditions: Conditions,
    probe: Callable[[State], Any],
    every: int,
    count: int,
) -> tuple[jax.Array, Any]:
    """Episodes as in `simulate`, traced at a reduced rate: (lengths, records).

    `probe(state)` is stored at the start and after every `every` control steps, `count` times, so
    records have shape (row, count + 1, ...) and a 10-minute episode costs kilobytes, not a copy of
    every state. The loop stops once every row has ended, leaving later records zero; a row that ended
    before the others repeats its final state.
    """

    def local(p, r, c, v):
        state0 = _start(env, r, c, v)
        zero = jnp.zeros(env.observation_size)
        state, _, _, records = _run(env, policy, p, state0, zero, every, count, probe)
        return state.steps, records

    return _per_row(mesh, local, params, rngs, conditions)


def final(
    mesh: Mesh,
    env: HopperEnv,
    policy: Policy,
    params,
    rngs: jax.Array,
    conditions: Conditions,
    keep: Callable[[State], Any],
    chunk: int,
) -> tuple[jax.Array, Any]:
    """Episodes as in `simulate`, to their ends: (lengths, `keep(final state)` of each row), for what
    an episode accumulates in its state (the hop task's log of hops) rather than what it passes
    through."""
    loops = control_steps(env.params.horizon_steps, env.action_repeat, chunk) // chunk

    def local(p, r, c, v):
        state0 = _start(env, r, c, v)
        state, *_ = _run(env, policy, p, state0, jnp.zeros(env.observation_size), chunk, loops)
        return state.steps, jax.vmap(keep)(state)

    return _per_row(mesh, local, params, rngs, conditions)


def _per_row(mesh: Mesh, local: Callable[..., Any], params, rngs: jax.Array, conditions: Conditions) -> Any:
    """`local(params, rngs, conditions, valid)` of rows split over the mesh (padded to a multiple of
    its devices, the padding dropped from every output)."""
    n = rngs.shape[0]
    padded = pad_to(n, mesh.devices.size)
    batch = PartitionSpec(mesh.axis_names[0])
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(batch,) * 4, out_specs=batch, check_vma=False)
    out = sharded(*_pad_rows((params, rngs, conditions), padded), jnp.arange(padded) < n)
    return jax.tree_util.tree_map(lambda x: x[:n], out)


def make_row_evaluator(
    env: HopperEnv, mesh: Mesh, policy: Policy, chunk: int = 100
) -> Callable[..., jax.Array]:
    """A jitted `(params, rngs, conditions) -> (episode lengths in simulation steps, returns)`: one
    episode per row, acting with `policy(row's params, state)`, so rows may differ in anything the
    policy reads from its parameters (weights, controller) and in their conditions."""
    max_steps = control_steps(env.params.horizon_steps, env.action_repeat, chunk)

    def evaluate(params, rngs: jax.Array, conditions: Conditions) -> tuple[jax.Array, jax.Array]:
        zero = jnp.zeros(env.observation_size)
        out = simulate(mesh, env, policy, params, rngs, conditions, zero, max_steps, chunk)
        return out.length_steps, out.returns

    # Replicated result: every process of a multi-process run can read all episodes' lengths.
    return jax.jit(evaluate, out_shardings=NamedSharding(mesh, PartitionSpec()))


def make_evaluator(env: HopperEnv, mesh: Mesh, chunk: int = 100) -> Callable[..., jax.Array]:
    """A jitted `(policy, rng, conditions) -> (episode lengths in simulation steps, returns)` for one
    LinearPolicy: one episode per row of `conditions`, each from its own seeded start drawn from
    `rng`."""
    evaluate_rows = make_row_evaluator(env, mesh, lambda p, s: p(s.obs), chunk)

    def evaluate(policy: LinearPolicy, rng: jax.Array, conditions: Conditions) -> tuple[jax.Array, jax.Array]:
        m = conditions.hold.shape[0]
        rows = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (m, *x.shape)), policy)
        return evaluate_rows(rows, jax.random.split(rng, m), conditions)

    return jax.jit(evaluate, out_shardings=NamedSharding(mesh, PartitionSpec()))


def device_mesh(num_devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first `num_devices` devices (None: all of them), of every process in a
    multi-process run."""
    devices = jax.devices()
    if num_devices is not None:
        if num_devices > len(devices):
            raise ValueError(f"num_devices={num_devices} but only {len(devices)} JAX devices exist")
        devices = devices[:num_devices]
    return Mesh(np.array(devices), ("batch",))
