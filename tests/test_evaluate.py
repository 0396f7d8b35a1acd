"""The paper's evaluations end to end on a tiny setting, and the control-rate emulation checked.

Every sweep here has 2 conditions x 2 episodes, so heights, frequency and perturbation share one compile
of the batched evaluator; the CLI test reuses the frames trace compiled by the module's run.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import time
import types
from pathlib import Path

import imageio_ffmpeg
import jax
import jax.numpy as jnp
import numpy as np
import PIL.Image
import pytest
from conftest import tilts_deg

from hopper_mjx import cli
from hopper_mjx import evaluate as ev
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import TrainConfig, to_dict
from hopper_mjx.env import EnvParams, HopperEnv
from hopper_mjx.policy import LinearPolicy, save_policy
from hopper_mjx.rollout import make_evaluator

HORIZON = 1000  # 1 s: a 1 m drop lands at 0.45 s, and the zero policy falls within the second
EPISODES = 2
SEED = 0
HEIGHTS = (0.05, 1.0)
HOLDS = (1, 2)
SCALES = (0.0, 4.0)


# The "change" action: a held change is reached in the first step, so the hold changes the outcome of
# a small random policy, and the equivalence tests below have teeth (a smooth "target" policy's
# episodes come out the same at 1000 and 500 Hz to the step). test_native covers "target" holds.
PARAMS = EnvParams(horizon_steps=HORIZON, action_meaning="change")


def _policy() -> LinearPolicy:
    """Small random gains: it survives the fall, lands, and falls soon after, each hold differently."""
    weights = 0.03 * jax.random.normal(jax.random.PRNGKey(1), (8, 44))
    return LinearPolicy(weights, jnp.zeros(44), jnp.ones(44), 3e-4)


@pytest.fixture(scope="module")
def evaluator() -> ev.Evaluator:
    return ev.build_evaluator(PARAMS)


@pytest.fixture(scope="module")
def outputs(evaluator: ev.Evaluator, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """Every experiment run once into one folder; returns the folder and each experiment's table."""
    out = tmp_path_factory.mktemp("evaluate")
    policy = _policy()
    tables = {
        "heights": ev.heights_experiment(evaluator, policy, out, EPISODES, SEED, HEIGHTS),
        "frequency": ev.frequency_experiment(evaluator, policy, out, EPISODES, SEED, HOLDS),
        "perturbation": ev.perturbation_experiment(evaluator, policy, out, EPISODES, SEED, SCALES),
        "long": ev.long_experiment(evaluator, policy, out, EPISODES, SEED),
        "frames": ev.frames_experiment(evaluator, policy, out, SEED),
    }
    return out, tables


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(
    ("name", "column", "values", "controllers"),
    [
        ("heights", "height_m", HEIGHTS, ev.CONTROLLERS),
        ("frequency", "control_hz", (1000.0, 500.0), ev.CONTROLLERS),
        ("perturbation", "scale", SCALES, ("policy", "lqr")),
    ],
)
def test_sweep_writes_figure_and_sane_tables(outputs, name, column, values, controllers) -> None:
    out, _ = outputs
    assert (out / f"{name}.png").stat().st_size > 10_000
    rows = _read_csv(out / f"{name}.csv")
    assert [(r["controller"], float(r[column])) for r in rows] == [
        (c, v) for c in controllers for v in values
    ]
    raw = json.loads((out / f"{name}.json").read_text())
    assert raw["horizon_s"] == pytest.approx(HORIZON * 1e-3) and raw["episodes"] == EPISODES
    for controller in controllers:
        assert np.shape(raw["lengths_s"][controller]) == (len(values), EPISODES)
    for r in rows:  # each table row summarises that condition's episodes in the JSON
        lengths = np.asarray(raw["lengths_s"][r["controller"]][list(values).index(float(r[column]))])
        assert float(r["mean_s"]) == pytest.approx(lengths.mean())
        assert (float(r["min_s"]), float(r["max_s"])) == pytest.approx((lengths.min(), lengths.max()))
        steps = np.round(lengths * 1e3).astype(int)
        assert float(r["success"]) == pytest.approx(np.mean(steps == HORIZON)), r


def test_zero_policy_falls_and_the_lqr_does_not(outputs) -> None:
    """At 1 m the do-nothing hopper tips over within the second; the LQR catches these landings."""
    table = outputs[1]["heights"]
    row = {(r["controller"], r["height_m"]): r for r in table}
    assert row[("zero", 1.0)]["mean_s"] < HORIZON * 1e-3
    assert row[("lqr", 1.0)]["success"] == 1.0


@pytest.mark.slow  # compiles an evaluation of its own: about 25 s cold
def test_hold_one_equals_plain_evaluation(evaluator: ev.Evaluator, outputs) -> None:
    """Deciding every step is the environment's own rate: the same lengths as the training evaluator's."""
    raw = json.loads((outputs[0] / "frequency.json").read_text())
    plain, _ = make_evaluator(evaluator.env, evaluator.mesh)(
        _policy(),
        jax.random.PRNGKey(SEED),
        Conditions.nominal(evaluator.env.params.drop_height, EPISODES, np),
    )
    np.testing.assert_array_equal(raw["lengths_s"]["policy"][0], np.asarray(plain) * evaluator.env.dt)


@pytest.mark.slow  # compiles an environment at the lower rate: about 40 s cold
def test_hold_equals_an_environment_at_the_lower_rate(evaluator: ev.Evaluator, outputs) -> None:
    """Holding the target 2 steps on the 1000 Hz environment is the 500 Hz environment, episode for episode;
    and it changes the outcome, so the comparison has teeth."""
    raw = json.loads((outputs[0] / "frequency.json").read_text())
    assert raw["holds"] == list(HOLDS)
    slow = HopperEnv(dataclasses.replace(PARAMS, control_frequency_hz=500.0))
    lengths, _ = make_evaluator(slow, evaluator.mesh)(
        _policy(), jax.random.PRNGKey(SEED), Conditions.nominal(slow.params.drop_height, EPISODES, np)
    )
    held = raw["lengths_s"]["policy"][HOLDS.index(2)]
    np.testing.assert_allclose(held, np.asarray(lengths) * slow.dt, atol=1e-12)
    assert held != raw["lengths_s"]["policy"][0]


def test_perturbation_scale_scales_the_seeded_start(evaluator: ev.Evaluator) -> None:
    """Scale 1 is the task's start bit for bit, 0 the exact symmetric drop, 4 four times the tilt and rate."""
    env, rng = evaluator.env, jax.random.PRNGKey(3)
    default = jax.jit(lambda r: env.reset(r))(rng)
    scaled = jax.jit(lambda r, s: env.reset(r, Conditions.nominal(1.0).replace(perturbation_scale=s)))
    one, zero, four = (scaled(rng, jnp.float32(s)) for s in (1.0, 0.0, 4.0))
    np.testing.assert_array_equal(one.data.qpos, default.data.qpos)
    np.testing.assert_array_equal(one.data.qvel, default.data.qvel)
    np.testing.assert_array_equal(zero.data.qvel, 0.0)
    np.testing.assert_array_equal(zero.data.qpos[3:7], [1.0, 0.0, 0.0, 0.0])
    rate = [np.linalg.norm(s.data.qvel[3:6]) for s in (default, four)]  # body axes: the norm is the rate
    assert rate[1] == pytest.approx(4.0 * rate[0], rel=1e-5)
    # From the quaternion in float64: arccos of a float32 cosine cannot resolve a milliradian.
    tilt = [
        2.0 * np.arcsin(np.linalg.norm(np.asarray(s.data.qpos[4:6], np.float64))) for s in (default, four)
    ]
    assert tilt[1] == pytest.approx(4.0 * tilt[0], rel=1e-4)


def test_long_run_is_traced_at_a_reduced_rate(evaluator: ev.Evaluator, outputs) -> None:
    out, tables = outputs
    every_s = ev.LONG_RECORD_S
    count = round(HORIZON * 1e-3 / every_s)
    trace = np.load(out / "long_trace.npz")
    assert trace["obs"].shape == (EPISODES, count + 1, 44)
    assert trace["leg_tilt_deg"].shape == trace["frame_tilt_deg"].shape == (EPISODES, count + 1)
    np.testing.assert_allclose(trace["t_s"], np.arange(count + 1) * every_s, atol=1e-9)
    meta = json.loads((out / "long.json").read_text())
    assert meta["records_per_episode"] == count + 1
    names = ("leg_tilt_deg", "frame_tilt_deg", "yaw_deg", "obs", "qpos", "act")
    assert meta["recorded_bytes"] == sum(trace[k].nbytes for k in names)
    for e, row in enumerate(tables["long"]):
        assert 0.0 <= row["length_s"] <= HORIZON * 1e-3 and row["stays_up"] == (row["length_s"] >= 1.0)
        alive = trace["alive"][e]
        assert alive[0] and np.all(np.isfinite(trace["obs"][e][alive]))
        # The recorded tilts are those of the recorded poses (float32 quaternions: 0.05 deg).
        leg, frame = tilts_deg(trace["qpos"][e][alive])
        np.testing.assert_allclose(trace["leg_tilt_deg"][e][alive], leg, atol=0.05)
        np.testing.assert_allclose(trace["frame_tilt_deg"][e][alive], frame, atol=0.05)
        assert row["max_leg_tilt_deg"] == pytest.approx(leg.max(), abs=0.05)
        assert row["max_frame_tilt_deg"] == pytest.approx(frame.max(), abs=0.05)
    assert (out / "long.png").stat().st_size > 10_000


def test_frames_show_the_drop_to_the_landing(outputs) -> None:
    out, tables = outputs
    rows = tables["frames"]
    times = [r["t_s"] for r in rows]
    assert times[0] == 0.0 and times == sorted(times) and len(rows) >= 4
    assert rows[0]["foot_gap_m"] == pytest.approx(1.0, abs=1e-3)
    assert min(r["foot_gap_m"] for r in rows) < 1e-3  # a frame at or after touchdown
    assert (out / "frames.png").stat().st_size > 10_000
    with PIL.Image.open(out / "frames.gif") as gif:
        assert gif.n_frames > len(rows) and gif.size == (320, 240)
        gif_frames = gif.n_frames
    video = imageio_ffmpeg.read_frames(str(out / "frames.mp4"))
    meta = next(video)
    assert tuple(meta["size"]) == (320, 240) and sum(1 for _ in video) == gif_frames


def test_strip_picks_drop_touchdown_and_stance() -> None:
    t = np.arange(0, 3.0001, 0.01)
    gaps = np.maximum(1.0 - 0.5 * 9.81 * t**2, 0.0)  # touches down at 0.45 s
    picks = ev.strip_indices(t, gaps, length_s=20.0)
    assert [round(t[i], 2) for i in picks] == [0.0, 0.23, 0.46, 0.49, 0.56, 0.76, 1.46, 3.0]
    assert ev.strip_indices(t, gaps, length_s=0.3)[-1] == 30  # an episode that ended mid-fall


def test_breaking_points() -> None:
    table = [
        {"controller": "a", "scale": s, "success": f}
        for s, f in ((0, 1.0), (1, 1.0), (2, 0.6), (4, 0.2), (8, 1.0))
    ]
    table += [{"controller": "b", "scale": s, "success": 0.0} for s in (0, 1)]
    assert ev.breaking_points(table, "scale") == {
        "a": {"last_all_success": 1, "first_below_half": 4},
        "b": {"last_all_success": None, "first_below_half": 0},
    }


def test_cli_evaluate(outputs, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The command reads the policy's task from its file; with the module's horizon it reuses the
    compiled frames trace. Bad input exits 2 naming the problem, before anything is simulated."""
    path = tmp_path / "policy.npz"
    save_policy(path, _policy(), to_dict(dataclasses.replace(TrainConfig(), env=PARAMS)), {})
    out = tmp_path / "out"
    args = ["evaluate", "--policy", str(path), "--experiment", "frames", "--out", str(out)]
    assert cli.main([*args, "--horizon-steps", str(HORIZON)]) == 0
    assert "frames (mjx):" in capsys.readouterr().out
    assert _read_csv(out / "frames.csv") == _read_csv(outputs[0] / "frames.csv")
    assert cli.main([*args, "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err
    assert cli.main([*args[:2], str(tmp_path / "missing.npz"), *args[3:]]) == 2
    assert "no such policy file" in capsys.readouterr().err


def test_evaluate_says_what_it_is_doing_while_its_batches_run(capsys: pytest.CaptureFixture[str]) -> None:
    """Between the compile line and the table, a line every period: first that the first batch is
    compiling (MJX) and running, then the episodes this experiment finished; none once it is over."""
    for engine, first in (("mjx", "compiling and running"), ("native", "running")):
        evaluator = types.SimpleNamespace(episodes_done=7, engine=engine)  # 7 from an earlier experiment
        with cli._progress_lines("heights", evaluator, every_s=0.05):
            time.sleep(0.3)
            evaluator.episodes_done += 40
            time.sleep(0.3)
        time.sleep(0.2)
        lines = capsys.readouterr().err.splitlines()
        assert len(lines) >= 4
        assert all(line.startswith("hopper-mjx: heights: ") for line in lines)
        assert lines[0].endswith(f" s, {first} its first batch")
        assert lines[-1].endswith(" s, 40 episodes finished")
        assert capsys.readouterr().err == ""


@pytest.mark.parametrize("state", ["missing", "empty", "foreign", "run"])
def test_evaluate_into_folders_that_hold_a_users_files(
    outputs, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], state: str
) -> None:
    """The user's files in --out, one of them named like an output (heights.png), stay byte-identical:
    the figure goes beside it and a warning names both; a rerun replaces only its own outputs. A run
    folder as --out is written into as any other folder (the run's files are not evaluate's names)."""
    heights = ev.Experiment(functools.partial(ev.heights_experiment, heights=HEIGHTS), EPISODES)
    monkeypatch.setitem(ev.EXPERIMENTS, "heights", heights)
    path = tmp_path / "policy.npz"
    save_policy(path, _policy(), to_dict(dataclasses.replace(TrainConfig(), env=PARAMS)), {})
    out = tmp_path / "out"
    mine = {"heights.png": b"my figure", "notes/plan.txt": b"plan"}
    if state != "missing":
        out.mkdir()
    if state == "foreign":
        for name, content in mine.items():
            (out / name).parent.mkdir(exist_ok=True)
            (out / name).write_bytes(content)
    if state == "run":
        (out / "config.json").write_text(json.dumps(to_dict(TrainConfig())))
    args = ["evaluate", "--policy", str(path), "--out", str(out), "--horizon-steps", str(HORIZON)]
    for _ in range(2):
        assert cli.main([*args, "--experiment", "heights", "--controllers", "policy"]) == 0
        err = capsys.readouterr().err
        assert "Traceback" not in err
        figure = "heights.1.png" if state == "foreign" else "heights.png"
        assert PIL.Image.open(out / figure).format == "PNG"
        assert (f"{out / 'heights.png'} was not written by hopper-mjx" in err) == (state == "foreign")
    if state == "foreign":
        assert {name: (out / name).read_bytes() for name in mine} == mine
        assert not (out / "heights.2.png").exists()
    if state == "run":
        assert json.loads((out / "config.json").read_text()) == to_dict(TrainConfig())


def test_cli_evaluate_runs_only_the_named_controllers(
    outputs, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--controllers policy` runs the sweep without its baselines, with the same episodes as the full
    sweep (the module's heights, so the compiled batch is shared); an experiment that runs the policy
    alone refuses another controller before anything is simulated."""
    heights = ev.Experiment(functools.partial(ev.heights_experiment, heights=HEIGHTS), EPISODES)
    monkeypatch.setitem(ev.EXPERIMENTS, "heights", heights)
    path = tmp_path / "policy.npz"
    save_policy(path, _policy(), to_dict(dataclasses.replace(TrainConfig(), env=PARAMS)), {})
    out = tmp_path / "out"
    args = ["evaluate", "--policy", str(path), "--out", str(out), "--horizon-steps", str(HORIZON)]
    assert cli.main([*args, "--experiment", "heights", "--controllers", "policy"]) == 0
    rows = _read_csv(out / "heights.csv")
    full = _read_csv(outputs[0] / "heights.csv")
    assert {r["controller"] for r in full} == set(ev.CONTROLLERS)
    assert rows == [r for r in full if r["controller"] == "policy"]
    capsys.readouterr()
    assert cli.main([*args, "--experiment", "frames", "--controllers", "lqr"]) == 2
    assert "--controllers: frames runs the policy alone" in capsys.readouterr().err
    assert not (out / "frames.csv").exists()
