"""Augmented Random Search (Mania, Guy, Recht 2018) for a static linear policy, on batched MJX rollouts.

One ARS iteration is one jitted function: draw N directions, simulate all 2N perturbed rollouts together
(the + and - rollout of a direction share one seeded start: common random numbers), stop simulating as
soon as every episode in the batch has ended, then update the running observation statistics and W.
The rollouts are split over the JAX devices with `shard_map`; each device stops its own batch as soon as
its own episodes have ended.

Variants: V1 (`PolicyConfig.normalize_observations=False`) acts on raw observations; V2 on observations
whitened by the running mean and std of every state visited in the rollouts. With `top_directions <
num_directions` only the best b directions, ranked by max(r+, r-), enter the update (V1-t / V2-t);
under randomised conditions, `directions_per_condition` ranks them within groups that share a start
and a draw of the conditions, so that a direction is compared with others that met the same drop.
The update direction is scaled by the standard deviation of the 2b returns used (or, with
`returns_std_within_groups`, of their deviations from each group's mean) and applied through an
optax optimiser (plain SGD with the step size reproduces the paper's update exactly).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hopper_mjx.conditions import ConditionRanges, Conditions, linear_ramp
from hopper_mjx.config import ARSConfig, PolicyConfig, RuntimeConfig
from hopper_mjx.env import OBS_SIZE, HopperEnv
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.rollout import Policy, RolloutStats, control_steps, simulate
from hopper_mjx.symmetry import equivariant_projection, symmetric_statistics
from hopper_mjx.warm_start import Start

STD_FLOOR = 1e-3
"""Smallest std used for whitening, in units of the raw observation. Rest lengths parked on a limit are
nearly constant; dividing by their ~0 std would turn round-off into huge policy inputs."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class Normalizer:
    """Running mean and variance of observations (Chan et al. parallel update, numerically stable)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def create(cls, size: int) -> Normalizer:
        return cls(jnp.zeros(size), jnp.ones(size), jnp.zeros(()))

    def std(self) -> jax.Array:
        return jnp.maximum(jnp.sqrt(self.var), STD_FLOOR)

    def merge(self, count: jax.Array, mean: jax.Array, m2: jax.Array) -> Normalizer:
        """Fold in a batch given its count, mean and sum of squared deviations from its mean."""
        total = self.count + count
        safe = jnp.maximum(total, 1.0)
        delta = mean - self.mean
        new_mean = self.mean + delta * count / safe
        old_m2 = self.var * self.count
        new_var = (old_m2 + m2 + delta**2 * self.count * count / safe) / safe
        keep = total == 0
        return Normalizer(
            mean=jnp.where(keep, self.mean, new_mean),
            var=jnp.where(keep, self.var, new_var),
            count=total,
        )

    def merge_centred(self, count: jax.Array, total: jax.Array, total_sq: jax.Array) -> Normalizer:
        """Fold in a batch given as its count and its sums of x - mean and (x - mean)^2 around this
        normaliser's current mean (how the rollouts accumulate them, to keep float32 sums accurate)."""
        offset = total / jnp.maximum(count, 1.0)
        m2 = jnp.maximum(total_sq - count * offset**2, 0.0)
        return self.merge(count, self.mean + offset, m2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class ARSState:
    """Everything that defines a run at an iteration boundary; checkpointed as one pytree."""

    weights: jax.Array
    normalizer: Normalizer
    opt_state: optax.OptState
    rng: jax.Array
    iteration: jax.Array
    episodes: jax.Array


def make_optimizer(cfg: ARSConfig) -> optax.GradientTransformation:
    if cfg.optimizer == "sgd":
        return optax.sgd(cfg.step_size)
    return optax.adam(cfg.step_size)


def best_directions(r_plus: jax.Array, r_minus: jax.Array, top: int, group: int = 1) -> jax.Array:
    """Indices of the `top` directions by max(r+, r-). With `group` > 1, consecutive groups of that
    many directions are ranked among themselves, each keeping the same share of `top`."""
    score = -jnp.maximum(r_plus, r_minus)
    if group == 1:
        return jnp.argsort(score)[:top]
    groups = score.shape[0] // group
    within = jnp.argsort(score.reshape(groups, group), axis=1)[:, : top // groups]
    return (within + group * jnp.arange(groups)[:, None]).ravel()


def ascent_direction(
    deltas: jax.Array,
    r_plus: jax.Array,
    r_minus: jax.Array,
    top: int,
    group: int = 1,
    std_within_groups: bool = False,
) -> tuple[jax.Array, jax.Array]:
    """ARS's update direction: the `best_directions`, each weighted by r+ - r-, divided by `top` times
    the std of the 2*top returns used (which makes the step size independent of the reward's scale).
    With `std_within_groups`, that std is taken around each group's own mean return, so that returns
    which differ between groups only by their conditions (a push at 2 s or at 15 s) do not shrink the
    step. Returns (direction, that std)."""
    best = best_directions(r_plus, r_minus, top, group)
    used = jnp.stack([r_plus[best], r_minus[best]])
    if std_within_groups:
        per_group = used.reshape(2, r_plus.shape[0] // group, -1)
        used = per_group - per_group.mean(axis=(0, 2), keepdims=True)
    sigma = jnp.maximum(jnp.std(used), 1e-6)
    return jnp.tensordot(r_plus[best] - r_minus[best], deltas[best], axes=1) / (top * sigma), sigma


class ARS:
    """Builds the jitted ARS iteration for one environment, search, policy form and device mesh; each
    direction's pair of rollouts runs under conditions drawn from `ranges` (default: the task's), in
    chunks of `chunk_control_steps` (hopper_mjx.rollout.simulate)."""

    def __init__(
        self,
        env: HopperEnv,
        cfg: ARSConfig,
        mesh: Mesh,
        ranges: ConditionRanges | None = None,
        policy: PolicyConfig | None = None,
        chunk_control_steps: int = RuntimeConfig.chunk_control_steps,
    ):
        self.env, self.cfg, self.mesh = env, cfg, mesh
        self.ranges = ConditionRanges() if ranges is None else ranges
        self.policy_cfg = PolicyConfig() if policy is None else policy
        self.chunk_control_steps = chunk_control_steps
        self.optimizer = make_optimizer(cfg)
        self.max_control_steps = control_steps(
            env.params.horizon_steps, env.action_repeat, chunk_control_steps
        )
        symmetric = self.policy_cfg.symmetric
        self.project = equivariant_projection(env) if symmetric else None
        unexercised = [OBS_SIZE + k for k in env.task.unexercised()]
        self.exercised = None
        if unexercised:
            self.exercised = jnp.ones(env.observation_size, jnp.float32).at[jnp.array(unexercised)].set(0.0)
        self.symmetrize = symmetric_statistics(env) if symmetric else None
        self.iteration = jax.jit(self._iteration)

    def replicate(self, state: ARSState) -> ARSState:
        """Place a state on every device of the mesh, as the jitted iteration returns it; an input with
        another placement would make `jit` compile the iteration a second time. Goes through host memory:
        in a multi-process run, device_put of a device-resident array onto the global mesh yields an
        array whose shards orbax cannot read (jax 0.10)."""
        return jax.device_put(jax.device_get(state), NamedSharding(self.mesh, PartitionSpec()))

    def init(self, seed: int, start: Start | None = None) -> ARSState:
        """The state before the first iteration: W = 0 and no statistics, or those of `start` (its
        columns on observations the task never exercises zeroed: `HopTask.unexercised`)."""
        weights = jnp.zeros((self.env.action_size, self.env.observation_size))
        normalizer = Normalizer.create(self.env.observation_size)
        if start is not None:
            weights = jnp.asarray(start.weights, jnp.float32)
            if self.exercised is not None:
                weights = weights * self.exercised
            normalizer = Normalizer(
                jnp.asarray(start.mean, jnp.float32),
                jnp.asarray(start.var, jnp.float32),
                jnp.asarray(start.observations, jnp.float32),
            )
        state = ARSState(
            weights=weights,
            normalizer=normalizer,
            opt_state=self.optimizer.init(weights),
            rng=jax.random.PRNGKey(seed),
            iteration=jnp.zeros((), jnp.int32),
            episodes=jnp.zeros((), jnp.int32),
        )
        return self.replicate(state)

    def noise_std(self, iteration: jax.Array) -> jax.Array:
        """The perturbations' std at `iteration` (`ARSConfig.noise_std_end`, `noise_decay`)."""
        cfg = self.cfg
        if cfg.noise_std_end is None:
            return jnp.asarray(cfg.noise_std)
        return cfg.noise_std + linear_ramp(iteration, *cfg.noise_decay) * (cfg.noise_std_end - cfg.noise_std)

    def perturbations(self, state: ARSState) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, Conditions]:
        """The iteration's draws: (next RNG state, N directions, 2N perturbed weights: all + then all
        -, 2N start keys and 2N conditions: the + and - rollout of a direction share both, and so do
        the directions of a group of `directions_per_condition`). Public so
        that another engine (benchmarks/peer_native.py) can run the very same episodes."""
        cfg = self.cfg
        rng, k_dir, k_start = jax.random.split(state.rng, 3)
        n = cfg.num_directions
        deltas = jax.random.normal(k_dir, (n, *state.weights.shape))
        if self.project is not None:
            deltas = self.project(deltas)
        if self.exercised is not None:
            deltas = deltas * self.exercised
        noise = self.noise_std(state.iteration)
        weights = jnp.concatenate([state.weights + noise * deltas, state.weights - noise * deltas])
        group = cfg.directions_per_condition
        starts = jax.random.split(k_start, n // group)
        # Drawn from a key folded off the starts' key, so that the task's own ranges leave every
        # other draw as it was before conditions existed.
        conditions = self.ranges.sample(
            jax.random.fold_in(k_start, 1),
            n // group,
            self.env.params.drop_height,
            self.env.dt,
            self.ranges.fraction(state.iteration),
            self.ranges.push_fraction(state.iteration),
        )
        conditions = self.ranges.ended_after_push(conditions, self.env.dt)
        starts, conditions = jax.tree_util.tree_map(
            lambda x: jnp.repeat(x, group, axis=0), (starts, conditions)
        )
        both = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x]), conditions)
        return rng, deltas, weights, jnp.concatenate([starts, starts]), both

    def _iteration(self, state: ARSState) -> tuple[ARSState, dict[str, jax.Array]]:
        cfg, env = self.cfg, self.env
        n = cfg.num_directions
        rng, deltas, weights, rngs, conditions = self.perturbations(state)
        out = self.rollouts(state.normalizer, weights, rngs, conditions)

        returns = out.returns
        ascent, sigma = ascent_direction(
            deltas,
            returns[:n],
            returns[n:],
            cfg.top_directions,
            cfg.directions_per_condition,
            cfg.returns_std_within_groups,
        )
        # optax minimises: hand it the negated ascent direction.
        updates, opt_state = self.optimizer.update(-ascent, state.opt_state, state.weights)

        normalizer = state.normalizer.merge_centred(out.obs_count, out.obs_sum, out.obs_sumsq)
        weights = optax.apply_updates(state.weights, updates)
        # Diverged episodes are already excluded from the statistics and score like falls; this guard
        # catches whatever still overflows, so a fault costs one iteration's update and never W itself.
        healthy = jnp.all(jnp.isfinite(weights)) & jnp.all(jnp.isfinite(normalizer.mean))
        healthy &= jnp.all(jnp.isfinite(normalizer.var))
        weights, normalizer, opt_state = jax.tree_util.tree_map(
            lambda new, old: jnp.where(healthy, new, old),
            (weights, normalizer, opt_state),
            (state.weights, state.normalizer, state.opt_state),
        )

        mean_len_s = out.length_steps.mean() * env.dt
        new_state = ARSState(
            weights=weights,
            normalizer=normalizer,
            opt_state=opt_state,
            rng=rng,
            iteration=state.iteration + 1,
            episodes=state.episodes + 2 * n,
        )
        metrics = {
            "mean_length_s": mean_len_s,
            "mean_return": out.returns.mean(),
            "max_length_s": out.length_steps.max() * env.dt,
            "sim_steps": out.length_steps.sum(),
            "sim_steps_computed": out.computed_steps.sum(),
            "sigma_returns": sigma,
            "noise_std": self.noise_std(state.iteration),
            "diverged_episodes": out.diverged.sum(),
            "update_skipped": ~healthy,
        }
        return new_state, metrics

    def rollouts(
        self, normalizer: Normalizer, weights: jax.Array, rngs: jax.Array, conditions: Conditions
    ) -> RolloutStats:
        """The episodes of perturbed `weights` (from `perturbations`), acting on observations whitened
        by `normalizer`. Public so that a study (experiments/direction_ranking.py) runs an iteration's
        very rollouts."""
        return simulate(
            self.mesh,
            self.env,
            self._policy(normalizer),
            weights,
            rngs,
            conditions,
            normalizer.mean,
            self.max_control_steps,
            self.chunk_control_steps,
        )

    def _policy(self, normalizer: Normalizer) -> Policy:
        mean, std = self.whitening(normalizer)
        scale = self.policy_cfg.action_scale
        return lambda w, s: LinearPolicy(w, mean, std, scale)(s.obs)

    def whitening(self, normalizer: Normalizer) -> tuple[jax.Array, jax.Array]:
        """(mean, std) the policy divides by: the running statistics for V2, identity for V1."""
        if self.policy_cfg.normalize_observations:
            if self.symmetrize is None:
                return normalizer.mean, normalizer.std()
            mean, var = self.symmetrize(normalizer.mean, normalizer.var)
            return mean, Normalizer(mean, var, normalizer.count).std()
        return jnp.zeros_like(normalizer.mean), jnp.ones_like(normalizer.var)

    def policy(self, state: ARSState) -> LinearPolicy:
        """The noiseless policy of a training state, as evaluated and exported."""
        mean, std = self.whitening(state.normalizer)
        return LinearPolicy(state.weights, mean, std, self.policy_cfg.action_scale)
