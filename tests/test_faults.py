"""Reliability: a run that is killed, interrupted or handed damaged files loses nothing already computed
and says what went wrong; numerical faults end their episode without poisoning W or the normaliser."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest
from conftest import EDGE_ROWS, TINY, Run, checkpoint_steps, learning_columns

from hopper_mjx import cli
from hopper_mjx import train as train_module
from hopper_mjx.ars import ARS
from hopper_mjx.config import to_dict
from hopper_mjx.env import ACTION_SIZE, OBS_SIZE, HopperEnv
from hopper_mjx.policy import LinearPolicy, PolicyFileError, load_info, load_policy, save_policy
from hopper_mjx.rollout import device_mesh
from hopper_mjx.run_folder import LOCK, RunFolder, read_metrics
from hopper_mjx.train import TrainingInterrupted, TrainState, build, start, train

RUNNER = Path(__file__).with_name("fault_runner.py")
CRASHES = {
    "kill_in_iteration": "KILL@iteration:3",
    "kill_in_checkpoint": "KILL@checkpoint:4",
    "ctrl_c_in_iteration": "INT@iteration:3",
    "sigterm_in_iteration": "TERM@iteration:3",
}


def _config_file(folder: Path) -> Path:
    path = folder / "tiny.json"
    path.write_text(json.dumps(to_dict(TINY)))
    return path


def _metric_lines(run: Path) -> list[int]:
    """The iteration of every line of the metrics file (json.loads fails on a torn line)."""
    return [json.loads(line)["iteration"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def _same_run(run: Path, rows: list[dict], reference: tuple[Path, list[dict]]) -> None:
    """`rows` (and the final policy in `run`) equal the uninterrupted reference run's."""
    ref_out, ref_rows = reference
    assert learning_columns(rows) == learning_columns(ref_rows)
    assert _metric_lines(run) == [1, 2, 3, 4]
    np.testing.assert_array_equal(
        load_policy(run / "policy_final.npz")[0].weights, load_policy(ref_out / "policy_final.npz")[0].weights
    )


CACHE_AFTER_FIRST = "cache_after_first.txt"
SECOND_WRITER = "second_writer"
COLD_LINES = "cold_lines"


@pytest.fixture(scope="module")
def crashed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple]:
    """Each CRASHES moment hit in its own `hopper-mjx train` process of TINY: name -> (run folder, exit
    code, stderr). They share the compilation cache root/xla: the first process runs alone and fills
    it (its entries are listed in root/CACHE_AFTER_FIRST), then the others run side by side from it.
    While the first compiles, a second `train` on its folder is started: SECOND_WRITER -> (the folder,
    its exit code, its stderr, the first's pid). COLD_LINES: the first's stderr lines, each with the
    seconds since it was launched."""
    root = tmp_path_factory.mktemp("crashes")
    config = _config_file(root)

    def launch(name: str) -> subprocess.Popen:
        command = [sys.executable, str(RUNNER), CRASHES[name], "train", "--config", str(config)]
        return subprocess.Popen(
            [*command, "--out", str(root / name)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, cli.CACHE_ENV: str(root / "xla")},
        )

    first, *others = CRASHES
    results = {}

    def finish(name: str, proc: subprocess.Popen) -> None:
        _, err = proc.communicate(timeout=900)
        results[name] = (root / name, proc.returncode, err)

    holder = launch(first)
    start = time.monotonic()
    timed: list[tuple[float, str]] = []  # the first process's stderr lines, with seconds since launch
    reader = threading.Thread(
        target=lambda: timed.extend((time.monotonic() - start, line) for line in holder.stderr), daemon=True
    )
    reader.start()
    lock = root / first / LOCK
    deadline = time.monotonic() + 600
    while (
        holder.poll() is None and time.monotonic() < deadline and not (lock.exists() and lock.stat().st_size)
    ):
        time.sleep(0.2)
    second = subprocess.run(  # a second `train` on the same folder while the first compiles
        [
            sys.executable,
            "-m",
            "hopper_mjx.cli",
            "train",
            "--config",
            str(config),
            "--out",
            str(root / first),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, cli.CACHE_ENV: str(root / "xla")},
    )
    results[SECOND_WRITER] = (root / first, second.returncode, second.stderr, holder.pid)
    holder.wait(timeout=900)
    reader.join(timeout=60)
    results[first] = (root / first, holder.returncode, "".join(line for _, line in timed))
    results[COLD_LINES] = timed
    xla = root / "xla"
    entries = [*xla.iterdir(), *(xla / "traced").iterdir()]
    (root / CACHE_AFTER_FIRST).write_text("\n".join(sorted(str(e.relative_to(xla)) for e in entries)))
    for name, proc in [(name, launch(name)) for name in others]:
        finish(name, proc)
    return results


@pytest.mark.slow  # the `crashed` processes: a cold CLI compile of their own, about 100 s
def test_cli_runs_keep_their_traced_and_compiled_programs_in_the_cache_folder(crashed) -> None:
    """The CLI's caches: the first run of TINY stores its traced iteration and evaluation in
    `traced/` and their executables in XLA's cache, and the three runs of the same shapes after it
    read both instead of tracing and compiling again (they add no entry to either). That those runs
    compute exactly what the in-process runs without a cache do, the resume tests below check."""
    root = next(iter(crashed.values()))[0].parent
    after_first = set((root / CACHE_AFTER_FIRST).read_text().split())
    names = ("jit_iteration", "jit_evaluate", "traced/iteration", "traced/evaluate")
    entries = {
        str(entry.relative_to(root / "xla"))
        for entry in [*(root / "xla").iterdir(), *(root / "xla" / "traced").iterdir()]
        if str(entry.relative_to(root / "xla")).startswith(names)
    }
    assert {name.split("-")[0] for name in after_first} >= set(names)
    assert entries <= after_first, entries - after_first


@pytest.mark.parametrize(
    ("environ", "expected"),
    [
        ({cli.CACHE_ENV: "/data/xla"}, Path("/data/xla")),
        ({cli.CACHE_ENV: "off"}, None),
        ({"XDG_CACHE_HOME": "/scratch/c"}, Path("/scratch/c/hopper-mjx/xla")),
        ({}, Path.home() / ".cache" / "hopper-mjx" / "xla"),
    ],
)
def test_cache_folder_follows_the_environment(monkeypatch, environ, expected) -> None:
    for name in (cli.CACHE_ENV, "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    for name, value in environ.items():
        monkeypatch.setenv(name, value)
    assert cli.compilation_cache_dir() == expected


# --- Kill, Ctrl-C, SIGTERM ------------------------------------------------------------------------------


@pytest.mark.slow  # the `crashed` processes (above)
def test_sigkill_during_an_iteration_resumes_from_the_last_checkpoint(crashed, uninterrupted) -> None:
    """SIGKILL while iteration 3 computes: rows 1-2 and checkpoint 2 survive. A torn last row (a kill in
    the middle of writing it) is dropped on resume, and the resumed run equals the uninterrupted one.
    The killed process's lock, left behind with its pid, does not block the resume, which takes it over
    and releases it at the end."""
    run, code, err = crashed["kill_in_iteration"]
    assert code == -signal.SIGKILL, err[-3000:]
    assert _metric_lines(run) == [1, 2] and checkpoint_steps(run) == [2]
    holder_pid = crashed[SECOND_WRITER][3]
    assert json.loads((run / LOCK).read_text())["pid"] == holder_pid
    with (run / "metrics.jsonl").open("a") as f:
        f.write('{"iteration": 3, "episo')
    _same_run(run, train(TINY, run, resume=True), uninterrupted)
    assert not (run / LOCK).exists()


@pytest.mark.slow  # the `crashed` processes (above)
def test_a_cold_train_says_what_it_compiles_and_reports_progress_in_time(crashed) -> None:
    """The first `train` of a config with an empty cache: its first line within seconds of launch, then,
    before compiling, what it compiles, that it is not cached yet, where it will be kept and how long
    that takes; a progress line within 10 s of the end of iteration 1 (and of every later line:
    iterations of TINY are short). A second run of the config says it reads the cache instead."""
    ours = re.compile(r"hopper-mjx: |\[[# ]{20}\] it ")  # not XLA's own lines (a slow-compile alarm)
    lines = [(t, text) for t, text in crashed[COLD_LINES] if ours.match(text)]
    run = crashed["kill_in_iteration"][0]
    texts = [text.rstrip("\n") for _, text in lines]
    # The goal is 5 s (4.2 s measured on the idle 2-core machine); the bound leaves a loaded CI host room.
    assert lines[0][0] <= 8.0, lines[:3]
    assert texts[0] == (
        f"hopper-mjx: training {run.parent / 'tiny.json'} into {run} (a new run): 4 iterations of 4 "
        "rollouts, an evaluation every 2 iterations"
    )
    assert texts[1].startswith(
        "hopper-mjx: compiling the ARS iteration (4 rollouts of up to 1 s on 1 device(s))"
    )
    assert f"{train_module.COLD_COMPILE} the first time; kept in {run.parent / 'xla'}" in texts[1]
    assert texts[2].startswith("hopper-mjx: the ARS iteration is ready (")
    first = next(i for i, text in enumerate(texts) if " it 1/4 " in text)
    assert first == 3, texts
    iteration_s = read_metrics(run / "metrics.jsonl")[0]["machine/iteration_s"]
    assert lines[first][0] - lines[2][0] <= iteration_s + 10.0
    warm = crashed["ctrl_c_in_iteration"][2]
    assert "reading the ARS iteration (4 rollouts of up to 1 s on 1 device(s)) and its evaluation" in warm
    assert "from the compilation cache in" in warm


@pytest.mark.slow  # the `crashed` processes (above)
def test_a_second_train_on_the_same_folder_exits_2_naming_the_first(crashed) -> None:
    """Two `train` processes on one --out: the second, started while the first holds the folder (it
    was compiling), exits 2 in one line naming the first's pid and host, and writes nothing there
    (the first's run continued to its kill at iteration 3, as the test above checks)."""
    run, code, err, holder_pid = crashed[SECOND_WRITER]
    assert code == 2, err[-3000:]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hopper-mjx: "), err
    assert f"{run} is being written by pid {holder_pid} on {socket.gethostname()}" in lines[0]


@pytest.mark.slow  # the `crashed` processes (above)
def test_sigkill_during_a_checkpoint_write_resumes_from_the_one_before(crashed, uninterrupted) -> None:
    """SIGKILL while checkpoint 4 is being written (all its files in orbax's temporary folder, not yet
    committed): it does not count; resume restores checkpoint 2, recomputes 3 and 4, drops their old
    rows, and clears the temporary folder."""
    run, code, err = crashed["kill_in_checkpoint"]
    assert code == -signal.SIGKILL, err[-3000:]
    assert _metric_lines(run) == [1, 2, 3, 4] and checkpoint_steps(run) == [2]
    assert list((run / "checkpoints").glob("4.orbax-checkpoint-tmp*")), "the kill must hit a write"
    assert not (run / "policy_final.npz").exists()
    _same_run(run, train(TINY, run, resume=True), uninterrupted)
    assert checkpoint_steps(run) == [2, 4] and not list((run / "checkpoints").glob("*tmp*"))


@pytest.mark.parametrize(
    ("crash", "name"), [("ctrl_c_in_iteration", "SIGINT"), ("sigterm_in_iteration", "SIGTERM")]
)
def test_ctrl_c_or_sigterm_finishes_the_iteration_writes_a_checkpoint_and_says_how_to_resume(
    crashed, uninterrupted, crash: str, name: str
) -> None:
    """SIGINT (Ctrl-C) or SIGTERM (`kill`, a cluster's preemption) while iteration 3 computes: the
    iteration completes, checkpoint 3 is written (off the every-2 schedule), exit code 130, the
    message gives the command that continues the run, and both policies of iteration 3 are written,
    marked unfinished (a sweep resumes such a run rather than skipping it)."""
    run, code, err = crashed[crash]
    assert code == 130, err[-3000:]
    assert f"{name}: stopped after iteration 3, checkpoint written" in err
    assert f"continue with: hopper-mjx train --config {run.parent / 'tiny.json'} --out {run} --resume" in err
    assert _metric_lines(run) == [1, 2, 3] and checkpoint_steps(run) == [2, 3]
    observed = sum(r["training/sim_steps"] for r in read_metrics(run / "metrics.jsonl"))
    info = {"iteration": 3, "episodes": 12, "observations": observed, "finished": False}
    assert load_info(run / "policy_final.npz") == info
    assert (run / "policy_best.npz").exists() and not RunFolder(run).is_finished()
    _same_run(run, train(TINY, run, resume=True), uninterrupted)


def test_a_signal_between_iterations_stops_the_same_way(
    uninterrupted, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGTERM between iterations 1 and 2 checkpoints iteration 1 and exits 130; `--resume` on the
    command line then finishes the run identically."""

    class TermAfterFirst(cli.Progress):
        def __call__(self, row: dict, cfg) -> None:
            if row["iteration"] == 1:
                signal.raise_signal(signal.SIGTERM)

    monkeypatch.setattr(cli, "Progress", TermAfterFirst)
    run, config = tmp_path / "run", str(_config_file(tmp_path))
    assert cli.main(["train", "--config", config, "--out", str(run)]) == 130
    assert "SIGTERM: stopped after iteration 1" in capsys.readouterr().err
    assert checkpoint_steps(run) == [1] and _metric_lines(run) == [1]
    assert cli.main(["train", "--config", config, "--out", str(run), "--resume"]) == 0
    _same_run(run, read_metrics(run / "metrics.jsonl"), uninterrupted)


def test_a_signal_in_the_last_iteration_finishes_the_run_then_stops_the_caller(tmp_path: Path) -> None:
    """A stop request during the last iteration: the run is complete (final policies written), and
    `train` still raises TrainingInterrupted, so a sweep does not start its next run."""

    def term_in_last(row: dict, cfg) -> None:
        if row["iteration"] == TINY.iterations:
            signal.raise_signal(signal.SIGTERM)

    with pytest.raises(TrainingInterrupted, match="SIGTERM: stopped after iteration 4"):
        train(TINY, tmp_path, progress=term_in_last)
    assert (tmp_path / "policy_final.npz").exists() and _metric_lines(tmp_path) == [1, 2, 3, 4]


def test_same_config_and_seed_give_the_same_metrics(uninterrupted, tmp_path: Path) -> None:
    """Determinism on one machine: a second run of TINY reproduces every learning metric exactly."""
    assert learning_columns(train(TINY, tmp_path)) == learning_columns(uninterrupted[1])


# --- Damaged checkpoints ------------------------------------------------------------------------------


def _forge(step_dir: Path, edit: Callable[[TrainState], TrainState]) -> None:
    """Replace a committed checkpoint by a well-formed one holding `edit(a valid tree)`."""
    _, ars, _ = build(TINY)
    tree = edit(dataclasses.replace(start(ars, TINY.seed), best_score=jnp.asarray(0.0)))
    forge = step_dir.parent.parent / "forge"
    manager = ocp.CheckpointManager(forge)
    manager.save(int(step_dir.name), args=ocp.args.StandardSave(tree))
    manager.wait_until_finished()
    manager.close()
    shutil.rmtree(step_dir)
    shutil.move(forge / step_dir.name, step_dir)
    shutil.rmtree(forge)


def _truncate(step_dir: Path) -> None:
    for f in step_dir.rglob("*"):
        if f.is_file() and f.stat().st_size > 100:
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _remove_data(step_dir: Path) -> None:
    for d in step_dir.rglob("d"):
        shutil.rmtree(d)


def _wrong_shapes(step_dir: Path) -> None:
    def edit(tree: TrainState) -> TrainState:
        return dataclasses.replace(
            tree, state=dataclasses.replace(tree.state, weights=jnp.zeros((ACTION_SIZE, OBS_SIZE - 1)))
        )

    _forge(step_dir, edit)


def _non_finite(step_dir: Path) -> None:
    def edit(tree: TrainState) -> TrainState:
        nan = jnp.full((ACTION_SIZE, OBS_SIZE), jnp.nan)
        return dataclasses.replace(tree, state=dataclasses.replace(tree.state, weights=nan))

    _forge(step_dir, edit)


DAMAGE = {
    "truncated": _truncate,
    "data_removed": _remove_data,
    "wrong_shapes": _wrong_shapes,
    "non_finite": _non_finite,
}


@pytest.mark.parametrize("damage", DAMAGE)
def test_damaged_newest_checkpoint_falls_back_to_the_one_before(
    uninterrupted, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    """Checkpoint 4 of a finished run damaged: `--resume` warns naming it, moves it to
    checkpoints_unreadable/ (nothing deleted), continues from checkpoint 2, and ends where the
    uninterrupted run ended."""
    run = tmp_path / "run"
    shutil.copytree(uninterrupted[0], run)
    DAMAGE[damage](run / "checkpoints" / "4")
    config = str(_config_file(tmp_path))
    assert cli.main(["train", "--config", config, "--out", str(run), "--resume"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 2, warnings
    assert warnings[0].startswith(f"hopper-mjx: warning: {run / 'checkpoints' / '4'} is unreadable (")
    assert warnings[1] == "hopper-mjx: warning: resuming from the older checkpoint 2"
    assert (run / "checkpoints_unreadable" / "4").is_dir()
    _same_run(run, read_metrics(run / "metrics.jsonl"), uninterrupted)


def test_no_readable_checkpoint_is_an_error_naming_the_folder(
    uninterrupted, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every checkpoint damaged: `--resume` exits 2 with one line (after the line saying which run it
    resumes) naming the checkpoint folder and each step's problem, and moves nothing, so trying again
    fails the same way rather than starting over."""
    run = tmp_path / "run"
    shutil.copytree(uninterrupted[0], run)
    for step in (2, 4):
        _truncate(run / "checkpoints" / str(step))
    config = str(_config_file(tmp_path))
    for _ in range(2):
        assert cli.main(["train", "--config", config, "--out", str(run), "--resume"]) == 2
        started, err = capsys.readouterr().err.split("\n", 1)
        assert started.startswith(f"hopper-mjx: training {config} into {run} (resuming)")
        assert err.startswith(f"hopper-mjx: {run / 'checkpoints'}: no readable checkpoint (step 4: ")
        assert "; step 2: " in err and err.count("\n") == 1, err
        assert checkpoint_steps(run) == [2, 4] and not (run / "checkpoints_unreadable").exists()
    assert _metric_lines(run) == [1, 2, 3, 4]


def test_a_step_damaged_twice_is_kept_twice(uninterrupted, tmp_path: Path) -> None:
    """Checkpoint 4 damaged, resumed (rewritten), damaged again, resumed: both damaged copies are kept,
    as checkpoints_unreadable/4 and 4.1."""
    run = tmp_path / "run"
    shutil.copytree(uninterrupted[0], run)
    for _ in range(2):
        _truncate(run / "checkpoints" / "4")
        train(TINY, run, resume=True)
    assert sorted(p.name for p in (run / "checkpoints_unreadable").iterdir()) == ["4", "4.1"]
    assert checkpoint_steps(run) == [2, 4]


def test_resume_with_another_config_is_refused(uninterrupted, tmp_path: Path) -> None:
    """Resuming a run with a config other than the one it was started with raises, naming the file,
    before any checkpoint is read or moved."""
    run = tmp_path / "run"
    shutil.copytree(uninterrupted[0], run)
    with pytest.raises(Exception, match=r"config\.json: the run was started with another config"):
        train(dataclasses.replace(TINY, seed=4), run, resume=True)
    assert checkpoint_steps(run) == [2, 4] and not (run / "checkpoints_unreadable").exists()


# --- Damaged policy files ---------------------------------------------------------------------------------


def _good_fields() -> dict:
    return {
        "format_version": np.int64(1),
        "weights": np.ones((ACTION_SIZE, OBS_SIZE), np.float32),
        "mean": np.zeros(OBS_SIZE, np.float32),
        "std": np.ones(OBS_SIZE, np.float32),
        "action_scale": np.float64(3e-4),
        "config": np.array(json.dumps(to_dict(TINY))),
        "info": np.array("{}"),
    }


def _policy_file(path: Path, case: str) -> None:
    fields = _good_fields()
    if case == "truncated":
        save_policy(path, LinearPolicy.zero(), to_dict(TINY), {})
        path.write_bytes(path.read_bytes()[:500])
        return
    if case == "not_a_policy":
        path.write_bytes(b"W = 0\n")
        return
    edits = {
        "wrong_weight_shape": {"weights": np.ones((ACTION_SIZE, OBS_SIZE - 1), np.float32)},
        "other_observation_size": {
            "weights": np.ones((ACTION_SIZE, 40), np.float32),
            "mean": np.zeros(40, np.float32),
            "std": np.ones(40, np.float32),
        },
        "non_finite_weights": {"weights": np.full((ACTION_SIZE, OBS_SIZE), np.nan, np.float32)},
        "zero_std": {"std": np.zeros(OBS_SIZE, np.float32)},
        "bad_action_scale": {"action_scale": np.float64(-1.0)},
        "text_weights": {"weights": np.full((ACTION_SIZE, OBS_SIZE), "x")},
        "config_not_json": {"config": np.array("{seed: 3")},
    }
    if case == "missing_std":
        del fields["std"]
    else:
        fields.update(edits[case])
    np.savez(path, **fields)


POLICY_CASES = {
    "truncated": "not a readable policy file",
    "not_a_policy": "not a readable policy file",
    "missing_std": "missing fields ['std']",
    "wrong_weight_shape": "do not match its task's W(8, 44)",
    "other_observation_size": "shapes W(8, 40), mean(40,), std(40,) do not match",
    "non_finite_weights": "non-finite weights",
    "zero_std": "std that is not positive",
    "bad_action_scale": "action_scale must be one positive number",
    "text_weights": "must be numbers",
    "config_not_json": "the stored config is not valid JSON",
}


@pytest.mark.parametrize("case", POLICY_CASES)
def test_damaged_policy_file_is_an_error_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    """`load_policy` raises PolicyFileError naming the file and the problem; `hopper-mjx evaluate` turns
    it into one line and exit code 2 before creating its output folder."""
    path = tmp_path / "policy.npz"
    _policy_file(path, case)
    with pytest.raises(PolicyFileError) as err:
        load_policy(path)
    assert str(err.value).startswith(f"{path}: ") and POLICY_CASES[case] in str(err.value)
    out = tmp_path / "out"
    args = ["evaluate", "--policy", str(path), "--experiment", "heights", "--out", str(out)]
    assert cli.main(args) == 2
    assert capsys.readouterr().err == f"hopper-mjx: {err.value}\n"
    assert not out.exists()


def test_policy_file_with_an_invalid_stored_config_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A policy whose stored config no longer validates (a hand edit) is refused naming file and key."""
    path = tmp_path / "policy.npz"
    save_policy(path, LinearPolicy.zero(), {**to_dict(TINY), "iterations": 0}, {})
    args = ["evaluate", "--policy", str(path), "--experiment", "heights", "--out", str(tmp_path / "o")]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hopper-mjx: {path}: the config stored") and "iterations" in err
    assert err.count("\n") == 1


# --- Numerical faults ------------------------------------------------------------------------------------


def test_nan_state_is_flagged_diverged_and_a_fall_is_not(edge_run: Run, drop_run: Run) -> None:
    """The edge start with a NaN velocity ends at its first step flagged `diverged`; the starts past a
    tilt limit and the falling drops end unflagged."""
    nan, leg_over = EDGE_ROWS.index("nan"), EDGE_ROWS.index("leg_over")
    assert edge_run.traj.done[nan, 0] and edge_run.traj.diverged[nan].all()
    assert edge_run.traj.done[leg_over, 0] and not edge_run.traj.diverged[leg_over].any()
    assert drop_run.traj.done[:, -1].any() and not drop_run.traj.diverged.any()


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_action_ends_the_episode_as_diverged(small_env_fns, value: float) -> None:
    """A NaN or infinite action (a policy that blew up) ends the episode at once, flagged, no reward,
    with a finite observation; the state is not stepped with it."""
    reset, step = small_env_fns
    state = reset(jax.random.key(0))
    action = jnp.zeros(ACTION_SIZE).at[3].set(value)
    after = step(state, action)
    assert bool(after.done) and bool(after.diverged)
    assert int(after.steps) == 0 and float(after.reward) == 0.0
    assert np.all(np.isfinite(np.asarray(after.obs))) and np.all(np.isfinite(np.asarray(after.data.qpos)))


def test_absurd_finite_action_is_clipped_not_a_fault(small_env: HopperEnv, small_env_fns) -> None:
    """An action of 1e30 m is clamped to the upper rest-length limit: the episode goes on, unflagged."""
    reset, step = small_env_fns
    state = reset(jax.random.key(0))
    after = step(state, jnp.full(ACTION_SIZE, 1e30))
    assert not bool(after.done) and not bool(after.diverged)
    np.testing.assert_allclose(np.asarray(after.target), small_env.rest_range[:, 1], rtol=1e-6)


def test_exploding_state_ends_the_episode_as_diverged(small_env: HopperEnv, small_env_fns) -> None:
    """A finite state spinning faster than max_speed (a numerical blow-up) ends the episode, flagged."""
    reset, step = small_env_fns
    state = reset(jax.random.key(0))
    qvel = state.data.qvel.at[4].set(10 * small_env.params.max_speed)
    after = step(dataclasses.replace(state, data=state.data.replace(qvel=qvel)), jnp.zeros(ACTION_SIZE))
    assert bool(after.done) and bool(after.diverged) and int(after.steps) == 0


class _NaNForHalf(ARS):
    """ARS whose policy outputs NaN for every perturbed W with a positive sum: injects one diverging
    rollout into each +/- pair."""

    def _policy(self, normalizer):
        act = super()._policy(normalizer)
        return lambda w, s: jnp.where(jnp.sum(w) > 0, jnp.nan, 1.0) * act(w, s)


@pytest.fixture(scope="module")
def faulty_ars() -> ARS:
    env, _, _ = build(TINY)
    return _NaNForHalf(env, TINY.ars, device_mesh(1))


@pytest.mark.slow  # an ARS of its own faulty policy compiled: about 35 s cold
def test_diverging_rollouts_are_counted_and_do_not_poison_the_update(faulty_ars: ARS) -> None:
    """From W = 0 exactly one rollout of each +/- pair diverges at its first step (later, those whose W
    has a positive sum): `diverged_episodes` counts them, and W and the normaliser are still updated
    with finite values from the healthy rollouts only."""
    state = faulty_ars.init(0)
    n = TINY.ars.num_directions
    for i in range(3):
        new, metrics = faulty_ars.iteration(state)
        if i == 0:
            assert int(metrics["diverged_episodes"]) == n
        assert not bool(metrics["update_skipped"])
        assert np.all(np.isfinite(np.asarray(new.weights)))
        assert not np.array_equal(np.asarray(new.weights), np.asarray(state.weights))
        for x in (new.normalizer.mean, new.normalizer.var):
            assert np.all(np.isfinite(np.asarray(x)))
        # Only healthy episodes' states enter the statistics: at most one per control step of each.
        healthy_steps = float(metrics["sim_steps"])
        assert 0 < float(new.normalizer.count - state.normalizer.count) <= healthy_steps
        state = new


@pytest.mark.slow  # shares the faulty ARS above
def test_a_non_finite_update_is_skipped_and_counted(faulty_ars: ARS) -> None:
    """The last guard: a state whose normaliser already overflowed (variance inf) cannot produce a finite
    update; the iteration keeps W and the normaliser as they were and flags `update_skipped`."""
    state = faulty_ars.init(0)
    normalizer = dataclasses.replace(state.normalizer, var=state.normalizer.var.at[0].set(jnp.inf))
    state = faulty_ars.replicate(dataclasses.replace(state, normalizer=normalizer))
    new, metrics = faulty_ars.iteration(state)
    assert bool(metrics["update_skipped"])
    np.testing.assert_array_equal(np.asarray(new.weights), np.asarray(state.weights))
    np.testing.assert_array_equal(np.asarray(new.normalizer.var), np.asarray(state.normalizer.var))
    assert int(new.iteration) == 1
