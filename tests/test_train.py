"""Training runs on disk: outputs, resume equivalence, and the command line's handling of bad input."""

import dataclasses
import json
import re
import shutil
import threading
import tomllib
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import STAND_REFERENCE, TINY, fingerprint, learning_columns
from mujoco import mjx

import hopper_mjx
from hopper_mjx import cli, ppo
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import MOVED_KEYS, TrainConfig, from_dict, to_dict
from hopper_mjx.config import load as load_config
from hopper_mjx.env import HopperEnv, HopperPhysics
from hopper_mjx.plots import plot_learning_curve
from hopper_mjx.policy import LinearPolicy, load_info, load_policy, save_policy
from hopper_mjx.run_folder import RENAMED_METRICS, RunFolder, read_metrics
from hopper_mjx.train import build, iterate, start, train
from hopper_mjx.warm_start import read_start

QUICK = Path(__file__).resolve().parent.parent / "experiments" / "configs" / "quick.json"
SHIPPED = Path(__file__).resolve().parent.parent / "policies" / "paper.npz"
DATA = Path(__file__).resolve().parent / "data"


def test_run_writes_its_outputs(uninterrupted):
    """A run leaves its config, one metrics row per iteration, both policies and the figure."""
    out, rows = uninterrupted
    assert [r["iteration"] for r in read_metrics(out / "metrics.jsonl")] == [1, 2, 3, 4]
    assert json.loads((out / "config.json").read_text()) == to_dict(TINY)
    policy, config = load_policy(out / "policy_final.npz")
    assert config == to_dict(TINY)
    assert policy.weights.shape == (8, 44) and np.any(np.asarray(policy.weights) != 0)
    assert (out / "policy_best.npz").exists() and (out / "learning_curve.png").stat().st_size > 1000
    assert all(0 < r["training/mean_length_s"] < 1.0 for r in rows), rows
    observed = sum(r["training/sim_steps"] for r in rows)  # every state of every rollout is whitened
    assert load_info(out / "policy_final.npz") == {
        "iteration": 4,
        "episodes": 16,
        "observations": observed,
        "finished": True,
    }
    best = load_info(out / "policy_best.npz")  # taken at an evaluation: iteration 2 or 4
    assert best["iteration"] in (2, 4) and best["episodes"] == 4 * best["iteration"]
    assert best["observations"] == sum(r["training/sim_steps"] for r in rows[: best["iteration"]])


def test_export_command_writes_the_checkpoints_policy(uninterrupted, tmp_path, capsys):
    """`hopper-mjx export` rewrites a run's lost policy files from its newest checkpoint: the final
    policy is the one the run itself wrote."""
    out, _ = uninterrupted
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    for name in ("policy_final.npz", "policy_best.npz"):
        (copy / name).unlink()
    assert cli.main(["export", str(copy)]) == 0
    assert "from checkpoint 4" in capsys.readouterr().out
    exported, _ = load_policy(copy / "policy_final.npz")
    written, _ = load_policy(out / "policy_final.npz")
    np.testing.assert_array_equal(exported.weights, written.weights)
    assert (copy / "policy_best.npz").exists()


def test_resume_reproduces_uninterrupted_run(uninterrupted, tmp_path):
    """Kill after iteration 3 (checkpoint at 2), resume: the metrics equal the uninterrupted run's."""
    _, full_rows = uninterrupted

    def crash(row, cfg):
        if row["iteration"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(TINY, tmp_path, progress=crash)
    assert len(read_metrics(tmp_path / "metrics.jsonl")) == 3
    resumed = train(TINY, tmp_path, resume=True)
    assert [r["iteration"] for r in read_metrics(tmp_path / "metrics.jsonl")] == [1, 2, 3, 4]
    assert learning_columns(resumed) == learning_columns(full_rows)


def _write(path: Path, raw) -> str:
    path.write_text(json.dumps(raw))
    return str(path)


@pytest.mark.parametrize(
    "path",
    sorted((Path(__file__).parents[1] / "experiments" / "configs").glob("*.json")),
    ids=lambda p: p.name,
)
def test_every_shipped_config_is_valid(path: Path, monkeypatch) -> None:
    """The configs a user is pointed to load, and read back as the same config; one that starts from
    a shipped policy file finds it from the repository's root, and that file fits it. A PPO config
    (`hopper_mjx.ppo`) is checked as one, its task as a training config."""
    raw = json.loads(path.read_text())
    if "ppo" in raw:
        run = ppo.load(path)
        assert run.task.env == from_dict(raw["task"]).env
        assert run.ppo.num_envs == raw["ppo"]["num_envs"]
        return
    cfg = load_config(path)
    assert from_dict(to_dict(cfg)) == cfg
    if cfg.start_from is not None:
        monkeypatch.chdir(path.parents[2])
        assert read_start(cfg, HopperEnv(cfg.env)).observations > 0


@pytest.mark.parametrize(
    ("raw", "key"),
    [
        ({"iterationz": 3}, "iterationz: unknown key"),
        ({"start_from": ""}, "start_from: value '' is out of range"),
        ({"start_from": 3}, "start_from: expected str or null"),
        ({"env": {"drop_height": -1.0}}, "env.drop_height"),
        ({"ars": {"num_directions": "many"}}, "ars.num_directions: expected int"),
        ({"ars": {"top_directions": 64, "num_directions": 8}}, "ars.top_directions"),
        ({"ars": {"directions_per_condition": 5}}, "ars.directions_per_condition: 5 must divide"),
        ({"ars": {"directions_per_condition": 16, "top_directions": 3}}, "ars.directions_per_condition"),
        ({"ars": {"directions_per_condition": 0}}, "ars.directions_per_condition"),
        ({"ars": {"noise_std_end": 0.0}}, "ars.noise_std_end"),
        ({"ars": {"noise_decay": [10, -1]}}, "ars.noise_decay"),
        ({"ars": {"rollout_solver_tolerance": 0.0}}, "ars.rollout_solver_tolerance: value 0.0"),
        ({"ars": {"rollout_solver_tolerance": 1.5}}, "ars.rollout_solver_tolerance: value 1.5"),
        ({"ars": {"rollout_solver_ls_iterations": 0}}, "ars.rollout_solver_ls_iterations: value 0"),
        ({"ars": {"rollout_solver_ls_iterations": 2.0}}, "ars.rollout_solver_ls_iterations: expected int"),
        ({"ars": {"returns_std_within_groups": True}}, "ars.returns_std_within_groups: true needs groups"),
        ({"env": {"control_frequency_hz": 300.0}}, "env.control_frequency_hz"),
        ({"env": {"horizon_steps": 1.5}}, "env.horizon_steps: expected int"),
        ({"policy": {"normalize_observations": 1}}, "policy.normalize_observations: expected bool"),
        ({"runtime": {"num_devices": "some"}}, "runtime.num_devices"),
        ({"ars": {"action_scale": -1.0}}, "policy.action_scale"),
        (
            {"ars": {"action_scale": 0.01}, "policy": {"action_scale": 0.01}},
            "ars.action_scale: this key moved to policy.action_scale, which the config also sets",
        ),
        ({"env": []}, "env: expected a JSON object"),
        ({"ars": {"reward_shift": 0.5}}, "ars.reward_shift: this option was removed"),
        ({"ars": {"curriculum_start_height": 0.2}}, "ars.curriculum_start_height: this option was removed"),
    ],
)
def test_bad_config_exits_2_naming_the_key_and_writes_nothing(tmp_path, capsys, raw, key):
    """Every invalid config stops with exit code 2, a one-line message naming the key, no output."""
    out = tmp_path / "run"
    code = cli.main(["train", "--config", _write(tmp_path / "c.json", raw), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert key in err and err.count("\n") == 1, err
    assert not out.exists()


def test_configs_stored_before_still_load_with_the_same_meaning():
    """The shipped paper policy's config as first written (tests/data): the flat layout, before the
    grouping by concern, and the removed options at their no-op values. It loads; every moved key is
    at its new place with its old value; the removed options are dropped; and it is today's shipped
    config of that policy exactly."""
    stored = json.loads((DATA / "config_before_grouping.json").read_text())
    cfg = from_dict(stored)
    assert stored["ars"]["reward_shift"] == 0.0 and "curriculum_increment" in stored["ars"]
    for old, new in MOVED_KEYS.items():
        *section, leaf = old.split(".")
        value = (stored[section[0]] if section else stored)[leaf]
        new_section, new_leaf = new.split(".")
        assert getattr(getattr(cfg, new_section), new_leaf) == value, old
    _, shipped = load_policy(SHIPPED)
    assert set(shipped) == {f.name for f in dataclasses.fields(TrainConfig)}
    assert from_dict(shipped) == cfg == from_dict(to_dict(cfg))


def test_metrics_stored_before_read_back_under_todays_keys(tmp_path):
    """Two rows of a metrics file written before the keys were grouped (one with an evaluation): every
    key reads back under its new name with its value, and the learning curve draws from them."""
    path = DATA / "metrics_before_grouping.jsonl"
    old = [json.loads(line) for line in path.read_text().splitlines()]
    rows = read_metrics(path)
    for before, after in zip(old, rows, strict=True):
        assert set(after) == {RENAMED_METRICS.get(k, k) for k in before}
        assert all(after[RENAMED_METRICS.get(k, k)] == v for k, v in before.items())
    assert rows[0]["eval/success"] == 0.4 and rows[1]["machine/wall_s"] == old[1]["wall_s"]
    assert all("/" in k for k in rows[0] if k not in ("iteration", "episodes"))
    plot_learning_curve([rows], tmp_path / "curve.png", 20.0)
    assert (tmp_path / "curve.png").stat().st_size > 0


def test_unreadable_config_exits_2(tmp_path, capsys):
    """A file that is not JSON, or not there, is a config error too."""
    bad = tmp_path / "c.json"
    bad.write_text("{not json")
    assert cli.main(["train", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert cli.main(["train", "--config", str(tmp_path / "none.json"), "--out", str(tmp_path / "o")]) == 2
    assert "config error" in capsys.readouterr().err


def test_existing_run_is_not_overwritten_without_a_flag(uninterrupted, tmp_path, capsys):
    """`train --out` onto a finished run refuses; the run's files are untouched."""
    out, _ = uninterrupted
    before = (out / "metrics.jsonl").read_text()
    cfg = _write(tmp_path / "c.json", to_dict(dataclasses.replace(TINY)))
    assert cli.main(["train", "--config", cfg, "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert (out / "metrics.jsonl").read_text() == before


@pytest.mark.slow  # a short learning run of its own shapes: about 3 minutes cold on 2 cores
def test_short_hopper_run_beats_the_zero_policy(tmp_path):
    """15 iterations of quick.json (480 episodes from the 1 m drop) lengthen the evaluated episodes
    by at least 40% over the do-nothing policy on the same 10 seeded starts."""
    quick = load_config(QUICK)
    cfg = dataclasses.replace(
        quick,
        iterations=15,
        evaluation=dataclasses.replace(quick.evaluation, every=15),
        runtime=dataclasses.replace(quick.runtime, checkpoint_every=15),
    )
    train(cfg, tmp_path)
    env, _, evaluate = build(cfg)
    policy, _ = load_policy(tmp_path / "policy_final.npz")
    key, starts = jax.random.PRNGKey(99), Conditions.nominal(cfg.env.drop_height, 10, np)
    learned = float(np.mean(evaluate(policy, key, starts)[0])) * env.dt
    zero = float(np.mean(evaluate(LinearPolicy.zero(), key, starts)[0])) * env.dt
    assert learned >= 1.4 * zero, (learned, zero)


@pytest.mark.slow  # a second environment compiled for the looser solver: about 25 s cold
def test_the_rollout_solver_settings_reach_the_rollouts_only():
    """`ars.rollout_solver_*` set the perturbed rollouts' MJX solver; the evaluator's model stays as
    written. After a touchdown (the solver's constraints are the contacts) the two models' states
    part, and stay close."""
    ars_cfg = dataclasses.replace(TINY.ars, rollout_solver_tolerance=1e-5, rollout_solver_ls_iterations=2)
    env, ars, _ = build(dataclasses.replace(TINY, ars=ars_cfg))
    written = HopperPhysics(TINY.env).mj_model.opt
    solver = lambda e: (float(e.model.opt.tolerance), e.model.opt.ls_iterations)  # noqa: E731
    assert solver(env) == (np.float32(written.tolerance), written.ls_iterations)
    assert solver(ars.env) == (np.float32(1e-5), 2)
    start = env.reset(jax.random.PRNGKey(0)).data

    def landing(model):
        # 0.6 s: 150 steps (one step into the contact) gave equal states on some CPUs.
        return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), start, None, 600)[0].qpos

    reference, loose = (np.asarray(jax.jit(landing)(e.model)) for e in (env, ars.env))
    assert 0 < np.abs(reference - loose).max() < 1e-4


def test_overwrite_says_what_it_deletes_and_starts_over(uninterrupted, tmp_path, capsys):
    """`--overwrite` is the one way a run is deleted: it says so, and the new run starts from scratch."""
    run = tmp_path / "run"
    shutil.copytree(uninterrupted[0], run)
    (run / "metrics.jsonl").write_text("")
    cfg = _write(tmp_path / "c.json", to_dict(TINY))
    assert cli.main(["train", "--config", cfg, "--out", str(run), "--overwrite"]) == 0
    assert f"--overwrite: deleting the run's files in {run}" in capsys.readouterr().err
    assert learning_columns(read_metrics(run / "metrics.jsonl")) == learning_columns(uninterrupted[1])


def test_the_loop_alone_gives_the_runs_rows_and_policy_and_writes_nothing(
    uninterrupted, tmp_path, monkeypatch
):
    """`iterate`, without a run folder: the same learning metrics and final W as `train`'s run of the
    same config, the last step marked last, and no file written anywhere."""
    out, rows = uninterrupted
    monkeypatch.chdir(tmp_path)
    env, ars, evaluate = build(TINY)
    steps = list(iterate(TINY, env, ars, evaluate, start(ars, TINY.seed)))
    assert learning_columns([s.row for s in steps]) == learning_columns(rows)
    assert [s.last for s in steps] == [False] * (len(steps) - 1) + [True]
    final, _ = load_policy(out / "policy_final.npz")
    np.testing.assert_array_equal(ars.policy(steps[-1].train_state.state).weights, final.weights)
    assert not list(tmp_path.iterdir())


@pytest.mark.slow  # its own iteration and evaluation compiled: about 50 s cold
def test_the_evaluation_is_compiled_beside_the_first_iteration_and_only_once():
    """`iterate` compiles its evaluation in a background thread at the start, and the first
    evaluation runs that executable: XLA builds it once, and not on the main thread. (Three episodes:
    a shape no other test evaluates, so this compile is this test's own.)"""
    cfg = dataclasses.replace(TINY, iterations=2, evaluation=dataclasses.replace(TINY.evaluation, episodes=3))
    compiles: list[bool] = []

    def listen(event: str, duration: float, fun_name: str = "", **_) -> None:
        if event == "/jax/core/compile/backend_compile_duration" and fun_name == "jit(evaluate)":
            compiles.append(threading.current_thread() is threading.main_thread())

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        env, ars, evaluate = build(cfg)
        steps = list(iterate(cfg, env, ars, evaluate, start(ars, cfg.seed)))
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert "eval/success" in steps[-1].row
    assert compiles == [False]


def test_same_episodes_evaluates_every_policy_on_the_same_draw():
    """With `evaluation.same_episodes` each evaluation of a run gets the same key (its starts and
    conditions); by default each draws its own. The evaluate function sees the keys."""

    class Recording:
        def __init__(self, evaluate):
            self.evaluate, self.keys = evaluate, []

        def lower(self, *args):
            return self.evaluate.lower(*args)

        def __call__(self, policy, key, conditions):
            self.keys.append(np.asarray(key))
            return self.evaluate(policy, key, conditions)

    env, ars, evaluate = build(TINY)
    keys = {}
    for same in (False, True):
        cfg = dataclasses.replace(TINY, evaluation=dataclasses.replace(TINY.evaluation, same_episodes=same))
        recording = Recording(evaluate)
        steps = list(iterate(cfg, env, ars, recording, start(ars, cfg.seed)))
        assert sum("eval/success" in s.row for s in steps) == len(recording.keys) == 2
        keys[same] = recording.keys
    assert not np.array_equal(*keys[False])
    np.testing.assert_array_equal(*keys[True])


def test_run_folder_round_trips_metrics_checkpoints_and_policies(tmp_path):
    _, ars, _ = build(TINY)
    progress = start(ars, TINY.seed)
    progress = dataclasses.replace(
        progress, state=dataclasses.replace(progress.state, weights=progress.state.weights + 0.25)
    )
    run = RunFolder(tmp_path / "run")
    run.start(TINY, resume=False)
    run.open_metrics([{"iteration": 1}])
    run.append({"iteration": 2})
    run.open_checkpoints()
    run.save_checkpoint(2, progress)
    run.close()
    assert read_metrics(run.metrics_path) == [{"iteration": 1}, {"iteration": 2}]
    assert run.saved_config() == TINY
    step, restored = RunFolder(tmp_path / "run").restore(start(ars, TINY.seed))
    assert step == 2
    np.testing.assert_array_equal(restored.state.weights, progress.state.weights)
    env = HopperPhysics(TINY.env)
    for finished in (False, True):
        run.export(TINY, env, ars.policy(restored.state), {"finished": finished}, restored.best, 1.5)
        assert run.is_finished() == finished
    assert load_policy(run.path / "policy_best.npz")[0].weights.shape == (8, 44)


def test_a_run_started_from_a_policy_file_acts_as_that_policy(uninterrupted):
    """`start_from`: the first state's policy is the file's (W rescaled to another action scale) and
    its whitening statistics go on from the file's count of states."""
    out, _ = uninterrupted
    path = out / "policy_final.npz"
    cfg = dataclasses.replace(
        TINY, start_from=str(path), policy=dataclasses.replace(TINY.policy, action_scale=0.03)
    )
    env, ars, _ = build(cfg)
    first = start(ars, cfg.seed, read_start(cfg, env)).state
    filed, _ = load_policy(path)
    starting = ars.policy(first)
    np.testing.assert_allclose(starting.weights * 0.03, filed.weights * filed.action_scale, rtol=1e-6)
    np.testing.assert_array_equal(starting.mean, filed.mean)
    np.testing.assert_allclose(starting.std, filed.std, rtol=1e-6)
    assert float(first.normalizer.count) == load_info(path)["observations"]


def test_fine_tuning_the_shipped_policy_stands_from_its_first_evaluation(uninterrupted, tmp_path):
    """Two iterations of TINY's short task started from policies/paper.npz: its first evaluation
    stands every episode for the whole horizon, where the same two iterations from zero do not."""
    cfg = dataclasses.replace(TINY, iterations=2, start_from=str(SHIPPED))
    rows = train(cfg, tmp_path)
    from_zero = uninterrupted[1][1]
    assert rows[-1]["eval/success"] == 1.0 > from_zero["eval/success"], (rows, from_zero)


def _policy_file(path: Path, env: dict | None = None, info: dict | None = None, weights=None) -> str:
    policy = LinearPolicy(
        np.zeros((8, 44)) if weights is None else weights, np.full(44, 0.1), np.full(44, 2.0), 0.01
    )
    config = to_dict(dataclasses.replace(TINY))
    config["env"].update(env or {})
    save_policy(path, policy, config, {"observations": 1000.0} if info is None else info)
    return str(path)


@pytest.mark.parametrize(
    ("make", "policy", "message"),
    [
        (lambda d: str(d / "none.npz"), {}, "no such policy file"),
        (lambda d: _policy_file(d / "p.npz", env={"observation_frame": "world"}), {}, "observation_frame"),
        (lambda d: _policy_file(d / "p.npz", info={}), {}, "info.observations"),
        (lambda d: _policy_file(d / "p.npz"), {"normalize_observations": False}, "whitens"),
        (
            lambda d: _policy_file(d / "p.npz", weights=np.random.default_rng(0).normal(size=(8, 44))),
            {},
            "symmetry",
        ),
    ],
    ids=["missing", "other-frame", "no-count", "whitening", "asymmetric"],
)
def test_a_start_file_that_does_not_fit_exits_2_naming_start_from(
    uninterrupted, tmp_path, capsys, make, policy, message
):
    """Before anything is written or deleted, even with --overwrite on an existing run."""
    run = tmp_path / "run"
    shutil.copytree(uninterrupted[0], run)
    raw = to_dict(dataclasses.replace(TINY, policy=dataclasses.replace(TINY.policy, **policy)))
    raw["start_from"] = make(tmp_path)
    config = _write(tmp_path / "c.json", raw)
    assert cli.main(["train", "--config", config, "--out", str(run), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "config error: start_from:" in err and message in err and err.count("\n") == 1, err
    assert (run / "metrics.jsonl").read_text() == (uninterrupted[0] / "metrics.jsonl").read_text()


def test_the_version_is_pyprojects_and_every_policy_file_records_it(uninterrupted, capsys) -> None:
    """`hopper-mjx --version` prints pyproject.toml's version; a run's policy files record it, and every
    shipped one records the version that trained it."""
    root = Path(__file__).resolve().parent.parent
    version = tomllib.loads((root / "pyproject.toml").read_text())["project"]["version"]
    assert hopper_mjx.__version__ == version
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert capsys.readouterr().out == f"hopper-mjx {version}\n"
    with np.load(uninterrupted[0] / "policy_final.npz") as fields:
        assert str(fields["hopper_mjx_version"]) == version
    for path in sorted((root / "policies").glob("*.npz")):
        with np.load(path) as fields:
            assert re.fullmatch(r"[0-9]+\.[0-9]+\.[0-9]+", str(fields["hopper_mjx_version"])), path


def test_standing_training_is_unchanged_bit_for_bit(uninterrupted) -> None:
    """ARS now maximises the task's summed rewards; for standing that sum is the episode length, so
    the shared run's metrics and its policy are the bits they were when ARS read the length itself."""
    out, rows = uninterrupted
    policy, _ = load_policy(out / "policy_final.npz")
    mean, weights = np.asarray(policy.mean), np.asarray(policy.weights)
    assert fingerprint(learning_columns(rows), weights, mean) == STAND_REFERENCE["tiny_training"]
