"""The hop evaluation (`hopper_mjx.evaluate.hopping`): what a cell's numbers mean, on a made-up log
of hops, and the experiment end to end on the shipped hop policy (native engine, one sequence a
cell). That a held command is every command of its episode is checked in test_tasks.py."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pytest

from hopper_mjx import cli
from hopper_mjx.config import from_dict
from hopper_mjx.env import HopperEnv
from hopper_mjx.evaluate.hopping import (
    HOP_HORIZON_STEPS,
    HOP_LIMIT_M,
    SEQUENCE_S,
    hop_cells,
    hop_experiment,
    hop_phases,
    summarise_cell,
    write_sequence,
)
from hopper_mjx.files import Outputs
from hopper_mjx.native import NativeEvaluator
from hopper_mjx.policy import load_policy
from hopper_mjx.tasks import LOGGED_HOPS

ROOT = Path(__file__).resolve().parent.parent
REQUIRED = (
    "command",
    "sequences",
    "standing_fraction",
    "apex_error_median_rel",
    "apex_error_p90_rel",
    "landing_error_median_rel",
)


def test_the_limit_is_the_limit_studys_highest_native_hop() -> None:
    study = json.loads((ROOT / "docs" / "results" / "hop_limit.json").read_text())
    apex = study["columns"].index("foot clearance at apex (mm)")
    native = [row[apex] for row in study["rows"] if row[1].startswith("native")]
    assert abs(HOP_LIMIT_M - max(native) / 1e3) < 1e-6


def test_the_cells_span_the_heights_directions_and_the_zero_command() -> None:
    cells = hop_cells()
    apexes = sorted({c["command"][0] for c in cells if c["kind"].startswith("in place")})
    assert len(apexes) >= 5 and apexes[0] == pytest.approx(0.2 * HOP_LIMIT_M, abs=1e-6)
    assert apexes[-1] == pytest.approx(0.8 * HOP_LIMIT_M, abs=1e-6)
    moves = [c["command"][1:] for c in cells if "deg" in c["kind"]]
    assert len(moves) == 16 and len({round(float(np.hypot(*m)), 6) for m in moves}) == 2
    assert [c["command"] for c in cells if c["kind"] == "stand"] == [[0.0, 0.0, 0.0]]
    held = [c for c in cells if c["hold"] == 2]
    assert len(held) == 5 and all(c["kind"].endswith("held 500 Hz") for c in held)


def test_a_cells_numbers_follow_from_its_log_of_hops() -> None:
    """Three sequences commanded a 20 mm apex and a 10 mm landing along y: ten hops 10% high that
    stand on (ends standing), nine hops (too few), ten hops 50% high that fall half a second after
    the tenth touchdown (short of the second it must stand)."""
    command = np.array([0.02, 0.0, 0.01])
    log = np.zeros((3, LOGGED_HOPS, 4))
    log[..., 2] = 0.005  # each hop lands 5 mm along y: half the commanded distance short
    log[0, :, 0], log[1, :9, 0], log[2, :, 0] = 0.022, 0.018, 0.03
    log[0, :, 3] = np.linspace(1500, 4000, LOGGED_HOPS)  # touchdowns (control steps of 1 ms)
    log[1, :9, 3] = np.linspace(1500, 3750, 9)
    log[1, 9:] = 0.0
    log[2, :, 3] = np.linspace(1500, 5000, LOGGED_HOPS)
    hops = np.array([12, 9, 10])
    lengths = np.array([8.0, 8.0, 5.5])
    cell = summarise_cell(command, lengths, hops, log, control_dt=0.001, end_s=8.0, horizon_s=20.0)
    assert cell["sequences"] == 3 and cell["standing_fraction"] == pytest.approx(1 / 3)
    assert cell["hops_logged"] == 29
    assert cell["apex_error_median_rel"] == pytest.approx(0.1) and cell[
        "apex_error_p90_rel"
    ] == pytest.approx(0.5)
    assert cell["landing_error_median_rel"] == pytest.approx(0.5) and cell["landing_drift_median_m"] is None
    assert 0.0 < cell["standing_ci95"][0] < 1 / 3 < cell["standing_ci95"][1] < 1.0


def test_the_hop_evaluation_writes_every_cell_for_the_shipped_hop_policy(tmp_path: Path) -> None:
    """One seeded sequence a cell on native MuJoCo (9 s episodes, so the zero command stands 9 s):
    the summary holds every cell with the fields the docs read, and the shipped policy hops higher
    when asked higher."""
    policy, raw = load_policy(ROOT / "policies" / "hop.npz")
    params = dataclasses.replace(from_dict(raw).env, horizon_steps=9000)
    evaluator = NativeEvaluator(HopperEnv(params), workers=1)
    hop_experiment(evaluator, policy, tmp_path, episodes=1, seed=3, media=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    cells = summary["cells"]
    commands = np.array([c["command"] for c in hop_cells()])
    np.testing.assert_allclose([c["command"] for c in cells], commands, atol=1e-7)
    assert all(key in c for c in cells for key in REQUIRED) and all(c["sequences"] == 1 for c in cells)
    in_place = [c for c in cells if c["cell"].startswith("in place") and c["hold"] == 1]
    assert all(c["hops_logged"] == LOGGED_HOPS for c in in_place)
    apex = [c["apex_median_m"] for c in in_place]
    assert apex == sorted(apex) and apex[-1] > apex[0] + 0.005
    assert summary["meta"]["engine"] == "native" and (tmp_path / "hop.png").stat().st_size > 10_000


@pytest.mark.slow
def test_a_sequence_is_written_as_a_video_and_a_strip_of_one_hop(tmp_path: Path) -> None:
    """The middle height's sequence of the shipped hop policy: an MP4 of the whole episode at 25
    frames a second, and the strip of one hop's five phases."""
    policy, raw = load_policy(ROOT / "policies" / "hop.npz")
    params = dataclasses.replace(from_dict(raw).env, horizon_steps=HOP_HORIZON_STEPS)
    evaluator = NativeEvaluator(HopperEnv(params), workers=1)
    command = np.array([0.5 * HOP_LIMIT_M, 0.0, 0.0], np.float32)
    write_sequence(evaluator, policy, Outputs(tmp_path), command, seed=3)
    video = imageio_ffmpeg.read_frames(str(tmp_path / "sequence.mp4"))
    meta = next(video)
    assert meta["fps"] == 25 and sum(1 for _ in video) == round(SEQUENCE_S * 25) + 1
    assert (tmp_path / "sequence_strip.png").stat().st_size > 50_000


def test_evaluate_refuses_the_hop_experiment_for_a_standing_policy(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["evaluate", "--policy", str(ROOT / "policies" / "paper.npz"), "--experiment", "hop"]
    assert cli.main([*args, "--out", str(tmp_path / "out")]) == 2
    assert "needs a policy of the hop task" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_phases_of_a_hop_are_found_on_a_known_path() -> None:
    """Six flights of a made-up foot path (100 records each: 60 of stance, 40 of flight), the frame
    dipping to its lowest 20 records into each stance: the phases of the fifth flight (index 4)."""
    t = np.arange(600)
    flight = (t % 100) >= 60
    gaps = np.where(flight, 0.02 * np.sin(np.pi * ((t % 100) - 59) / 41), 0.0)
    frame_z = 0.1 - 0.01 * np.exp(-(((t % 100) - 20) ** 2) / 20.0)
    phases = hop_phases(gaps, frame_z, 0.001, 4)
    takeoff = 400 + 60
    assert phases == {
        "crouch": 420,
        "thrust": (420 + takeoff) // 2,
        "take-off": takeoff,
        "apex": takeoff + int(np.argmax(gaps[takeoff:500])),
        "touchdown": 500,
    }
    assert hop_phases(gaps, frame_z, 0.001, 6) is None
