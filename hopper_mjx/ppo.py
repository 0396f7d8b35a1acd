"""Brax PPO on the Playground environment for a wall-clock budget, keeping policy snapshots.

    python -m hopper_mjx.ppo --config experiments/configs/ppo.json --minutes 2 --out runs/ppo

Brax's `ppo.train` runs unmodified, through Playground's `wrap_for_brax_training`; this module only
picks its hyperparameters from a config, stops it when the budget is spent, and writes the policy at
each requested minute (and at the end) as an MLP policy file (`hopper_mjx.mlp_policy`) that the
Gymnasium environment replays. The clock starts before Brax compiles anything, as ARS's does, so
compilation is part of every budget. Brax's own evaluator is off: policies are scored afterwards by
the project's evaluation code, the same for every learner.

A config is JSON with two sections: `task` (a training config's `env` and `conditions`, as for ARS)
and `ppo` (`PPOConfig`, Brax's arguments of the same names). Loading one needs none of the extras;
training needs `[playground]`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hopper_mjx import config as config_lib
from hopper_mjx.mlp_policy import MLPPolicy, save_mlp_policy


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Brax PPO's hyperparameters (names as `brax.training.agents.ppo.train` has them), plus
    `epoch_env_steps`: environment steps between the points where a snapshot can be taken and the
    budget is checked (Brax's `num_timesteps / num_evals`)."""

    num_envs: int = 128
    episode_length: int = 1000
    unroll_length: int = 20
    batch_size: int = 64
    num_minibatches: int = 8
    num_updates_per_batch: int = 4
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-3
    discounting: float = 0.99
    gae_lambda: float = 0.95
    reward_scaling: float = 1.0
    clipping_epsilon: float = 0.2
    max_grad_norm: float = 1.0
    normalize_observations: bool = True
    policy_hidden_layer_sizes: tuple[int, ...] = (32, 32, 32, 32)
    value_hidden_layer_sizes: tuple[int, ...] = (256, 256, 256, 256, 256)
    epoch_env_steps: int = 204_800

    def validate(self) -> None:
        checks = {
            "num_envs": self.num_envs >= 1,
            "episode_length": self.episode_length >= 1,
            "unroll_length": self.unroll_length >= 1,
            "batch_size": self.batch_size >= 1
            and (self.batch_size * self.num_minibatches) % self.num_envs == 0,
            "num_minibatches": self.num_minibatches >= 1,
            "num_updates_per_batch": self.num_updates_per_batch >= 1,
            "learning_rate": self.learning_rate > 0,
            "entropy_cost": self.entropy_cost >= 0,
            "discounting": 0 < self.discounting <= 1,
            "gae_lambda": 0 <= self.gae_lambda <= 1,
            "reward_scaling": self.reward_scaling > 0,
            "clipping_epsilon": self.clipping_epsilon > 0,
            "max_grad_norm": self.max_grad_norm > 0,
            "policy_hidden_layer_sizes": all(n >= 1 for n in self.policy_hidden_layer_sizes),
            "value_hidden_layer_sizes": all(n >= 1 for n in self.value_hidden_layer_sizes),
            "epoch_env_steps": self.epoch_env_steps >= self.env_steps_per_update(),
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(
                    f"{name}: value {getattr(self, name)!r} is out of range"
                    + (
                        " (batch_size * num_minibatches must be a multiple of num_envs)"
                        if name == "batch_size"
                        else ""
                    )
                )

    def env_steps_per_update(self) -> int:
        return self.batch_size * self.unroll_length * self.num_minibatches


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A PPO run's whole config: the task (a training config) and the learner."""

    task: config_lib.TrainConfig = dataclasses.field(default_factory=config_lib.TrainConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)

    def validate(self) -> None:
        """Each section validates itself as it is built."""


def load(path: str | Path) -> RunConfig:
    return config_lib.build(RunConfig, config_lib.read_json(path))


def allow_brax_on_this_jax() -> None:
    """Brax 0.14.2 (the newest) still calls `jax.device_put_replicated`, which jax 0.10 (this project's
    pin) deprecated to an AttributeError while still shipping it; make it the DeprecationWarning it
    was, so that Brax runs unmodified beside the project's jax."""
    import jax
    from jax._src import api

    for name in ("device_put_replicated", "device_put_sharded"):
        message, function = jax._deprecations[name]
        if function is None:
            jax._deprecations[name] = (message, getattr(api, name))


class BudgetSpent(Exception):
    """Raised from Brax's callback to end its training loop when the wall-clock budget is spent."""


def mlp_of(params: Any, action_scale_m: float, config: dict[str, Any], info: dict[str, Any]) -> MLPPolicy:
    """The MLP policy file's content of Brax PPO's (normaliser, policy, value) parameters."""
    normalizer, policy, _ = params
    layers = policy["params"]
    names = sorted(layers, key=lambda name: int(name.split("_")[-1]))
    return MLPPolicy(
        tuple(np.asarray(layers[n]["kernel"], np.float64) for n in names),
        tuple(np.asarray(layers[n]["bias"], np.float64) for n in names),
        np.asarray(normalizer.mean, np.float64),
        np.asarray(normalizer.std, np.float64),
        action_scale_m,
        config,
        info,
    )


def train(
    run: RunConfig,
    minutes: float,
    out: Path,
    seed: int = 0,
    snapshots: tuple[float, ...] = (),
    say: Callable[[str], None] = print,
) -> list[Path]:
    """Train for `minutes` of wall-clock; writes `policy_<m>min.npz` at each of `snapshots` (minutes)
    and `policy.npz` at the end, and `progress.jsonl`; returns the policy files written."""
    import jax
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo
    from mujoco_playground import wrapper

    from hopper_mjx.playground import TensegrityHopperStand, default_config

    allow_brax_on_this_jax()
    start = time.monotonic()
    env = TensegrityHopperStand(default_config(json.loads(config_lib.to_json(run.task))))
    task = json.loads(config_lib.to_json(env.task_config))
    interface = env.core.interface()
    interface["policy"] = (
        "action = action_scale_m * tanh(first 8 outputs of MLP((observation - mean) / std)), swish "
        "between the layers (hopper_mjx.mlp_policy)"
    )
    hp = run.ppo
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(
            f"{out} is not empty; nothing was written: train PPO into a new or empty folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    marks = sorted(m for m in snapshots if m < minutes)
    written: list[Path] = []
    progress = (out / "progress.jsonl").open("a")

    def save(name: str, params: Any, steps: int, elapsed: float) -> None:
        info = {"learner": "brax ppo", "seed": seed, "wall_clock_s": round(elapsed, 1), "env_steps": steps}
        path = out / name
        save_mlp_policy(path, mlp_of(params, env.action_scale_m, task, info), interface)
        written.append(path)

    def on_params(step: int, _make_policy: Any, params: Any) -> None:
        elapsed = time.monotonic() - start
        progress.write(json.dumps({"env_steps": int(step), "wall_clock_s": round(elapsed, 1)}) + "\n")
        progress.flush()
        while marks and elapsed >= marks[0] * 60:
            save(f"policy_{marks.pop(0):g}min.npz", params, int(step), elapsed)
        if elapsed >= minutes * 60:
            save("policy.npz", params, int(step), elapsed)
            raise BudgetSpent
        say(f"ppo: {elapsed:6.0f} s, {int(step):,} environment steps")

    network = lambda obs_size, action_size, **kw: ppo_networks.make_ppo_networks(  # noqa: E731
        obs_size,
        action_size,
        policy_hidden_layer_sizes=hp.policy_hidden_layer_sizes,
        value_hidden_layer_sizes=hp.value_hidden_layer_sizes,
        **kw,
    )
    ceiling = hp.epoch_env_steps * 100_000  # never reached: the budget ends the run
    say(f"ppo: training for {minutes:g} min into {out} (Brax compiles its training epoch first)")
    try:
        ppo.train(
            environment=env,
            num_timesteps=ceiling,
            num_evals=math.ceil(ceiling / hp.epoch_env_steps) + 1,
            run_evals=False,
            wrap_env_fn=wrapper.wrap_for_brax_training,
            episode_length=hp.episode_length,
            num_envs=hp.num_envs,
            unroll_length=hp.unroll_length,
            batch_size=hp.batch_size,
            num_minibatches=hp.num_minibatches,
            num_updates_per_batch=hp.num_updates_per_batch,
            learning_rate=hp.learning_rate,
            entropy_cost=hp.entropy_cost,
            discounting=hp.discounting,
            gae_lambda=hp.gae_lambda,
            reward_scaling=hp.reward_scaling,
            clipping_epsilon=hp.clipping_epsilon,
            max_grad_norm=hp.max_grad_norm,
            normalize_observations=hp.normalize_observations,
            network_factory=network,
            seed=seed,
            policy_params_fn=on_params,
        )
    except BudgetSpent:
        pass
    finally:
        progress.close()
    jax.clear_caches()
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hopper_mjx.ppo", description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, default=Path("experiments/configs/ppo.json"))
    parser.add_argument("--minutes", type=float, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--snapshots", default="", help="minutes at which to keep a policy, e.g. 5,15")
    args = parser.parse_args(argv)
    try:
        run = load(args.config)
    except config_lib.ConfigError as err:
        raise SystemExit(f"python -m hopper_mjx.ppo: {args.config}: {err}") from None
    snapshots = tuple(float(m) for m in args.snapshots.split(",") if m)
    try:
        paths = train(run, args.minutes, args.out, args.seed, snapshots)
    except FileExistsError as err:
        raise SystemExit(f"python -m hopper_mjx.ppo: {err}") from None
    for path in paths:
        print(f"ppo: wrote {path}")


if __name__ == "__main__":
    main()
