"""One ARS run, four device layouts: 1 device, 2 local devices, 3 local devices (4 rollouts padded to 6)
and 2 processes joined by `jax.distributed` on localhost with one CPU device each. The seed fixes W.
Slow checks (`pytest -m slow`)."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY, checkpoint_steps, learning_columns

from hopper_mjx.config import TrainConfig, to_dict
from hopper_mjx.policy import load_policy
from hopper_mjx.run_folder import read_metrics
from hopper_mjx.train import train

# Four layouts, two of them real processes that each compile the run: about 5 minutes on 2 cores.
pytestmark = pytest.mark.slow

FAULT_RUNNER = str(Path(__file__).with_name("fault_runner.py"))


def _layout(num_devices: int | str, distributed: bool = False) -> TrainConfig:
    """TINY on another device layout."""
    runtime = dataclasses.replace(TINY.runtime, num_devices=num_devices, distributed=distributed)
    return dataclasses.replace(TINY, runtime=runtime)


TWO_PROCESSES = _layout("all", distributed=True)
THREE_DEVICES = _layout(3)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train_command(cfg, folder: Path, name: str) -> list[str]:
    config = folder / f"{name}.json"
    config.write_text(json.dumps(to_dict(cfg)))
    return [
        sys.executable,
        "-m",
        "hopper_mjx.cli",
        "train",
        "--config",
        str(config),
        "--out",
        str(folder / name),
    ]


def _cluster_env() -> dict[str, str]:
    """Environment for one 2-process run on localhost (each process adds its JAX_PROCESS_ID)."""
    return {
        **os.environ,
        "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{_free_port()}",
        "JAX_NUM_PROCESSES": "2",
        "JAX_NUM_CPU_DEVICES": "1",
    }


def _start(command: list, env: dict[str, str] | None = None) -> subprocess.Popen:
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def layouts(tmp_path_factory: pytest.TempPathFactory, uninterrupted) -> dict[str, Path]:
    """Run folder of TINY trained in each layout, plus "two_processes_sigterm": a 2-process run whose
    process 0 alone gets SIGTERM while iteration 3 computes. The fresh processes run side by side with
    the in-process 2-device run; {name}.err holds each process's stderr."""
    root = tmp_path_factory.mktemp("layouts")
    procs = {}
    cluster = _cluster_env()
    for i in (0, 1):
        env = {**cluster, "JAX_PROCESS_ID": str(i)}
        procs[f"two_processes.{i}"] = _start(_train_command(TWO_PROCESSES, root, "two_processes"), env)
    cluster = _cluster_env()
    for i in (0, 1):
        env = {**cluster, "JAX_PROCESS_ID": str(i)}
        command = _train_command(TWO_PROCESSES, root, "two_processes_sigterm")
        if i == 0:
            command = [sys.executable, FAULT_RUNNER, "TERM@iteration:3", *command[3:]]
        procs[f"two_processes_sigterm.{i}"] = _start(command, env)
    procs["three_devices"] = _start(_train_command(THREE_DEVICES, root, "three_devices"))
    train(_layout(2), root / "two_devices")
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=900)
        (root / f"{name}.err").write_text(err)
        expected = 130 if "sigterm" in name else 0
        assert proc.returncode == expected, err[-3000:]
    names = ("two_devices", "three_devices", "two_processes", "two_processes_sigterm")
    return {"one_device": uninterrupted[0], **{n: root / n for n in names}}


def _run(folder: Path):
    policy, _ = load_policy(folder / "policy_final.npz")
    return policy, read_metrics(folder / "metrics.jsonl")


def test_two_processes_equal_two_local_devices_bit_for_bit(layouts) -> None:
    """The same mesh of 2 devices, across processes or inside one: identical W, normaliser and metrics
    (each device simulates the same rows with the same program)."""
    (p_proc, rows_proc), (p_dev, rows_dev) = _run(layouts["two_processes"]), _run(layouts["two_devices"])
    for field in ("weights", "mean", "std"):
        np.testing.assert_array_equal(getattr(p_proc, field), getattr(p_dev, field))
    assert learning_columns(rows_proc) == learning_columns(rows_dev)
    assert [r["iteration"] for r in rows_proc] == [1, 2, 3, 4]


@pytest.mark.parametrize("layout", ["two_devices", "three_devices", "two_processes"])
def test_every_layout_gives_the_one_device_run(layouts, layout: str) -> None:
    """Against one device: the same episode lengths and evaluations, and W and the normaliser equal to
    float32 rounding; the padding rows of the 3-device layout change nothing. (XLA vectorises a batch of
    4 rows differently from one of 2, and the compacting loop steps a device's live rows in groups
    whose sizes follow its share of the batch, so a row's physics can differ in the last bits; the
    observation sums are taken in a fixed order, so that this is the only difference left. Over 4
    iterations it reached 4e-5 of the smallest whitening stds; since the environment state carries its
    conditions, latency history and noise stream (a larger loop carry, fused differently), 1.7e-3 of
    the two foot-velocity stds, 0.0375 m/s, while lengths, evaluations and W still agree as before.)"""
    (p, rows), (p1, rows1) = _run(layouts[layout]), _run(layouts["one_device"])
    for key in (
        "training/sim_steps",
        "training/mean_length_s",
        "training/max_length_s",
        "eval/mean_length_s",
        "episodes",
        "training/diverged_episodes",
    ):
        assert [r.get(key) for r in rows] == [r.get(key) for r in rows1], key
    np.testing.assert_allclose(p.weights, p1.weights, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(p.mean, p1.mean, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(p.std, p1.std, rtol=3e-3, atol=1e-6)
    assert np.any(p.weights != 0)


def test_a_two_process_run_resumes_in_one_process(layouts, tmp_path: Path) -> None:
    """The device layout is not part of the experiment: the 2-process run, cut back to checkpoint 2,
    resumes in one process on 2 local devices and ends with the same W."""
    run = tmp_path / "run"
    shutil.copytree(layouts["two_processes"], run)
    shutil.rmtree(run / "checkpoints" / "4")
    (run / "policy_final.npz").unlink()
    rows = train(_layout(2), run, resume=True)
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    np.testing.assert_array_equal(_run(run)[0].weights, _run(layouts["two_processes"])[0].weights)
    assert json.loads((run / "config.json").read_text())["runtime"]["distributed"] is False


def test_a_signal_to_one_process_stops_every_process_at_the_same_iteration(layouts, tmp_path: Path) -> None:
    """SIGTERM to process 0 alone while iteration 3 computes: both processes agree to stop after it,
    write checkpoint 3 together and exit 130; the run then resumes in one process to the same W."""
    run = layouts["two_processes_sigterm"]
    err0 = (run.parent / "two_processes_sigterm.0.err").read_text()
    err1 = (run.parent / "two_processes_sigterm.1.err").read_text()
    assert "SIGTERM: stopped after iteration 3" in err0
    assert "a signal to another process of the run: stopped after iteration 3" in err1
    assert checkpoint_steps(run) == [2, 3] and [
        r["iteration"] for r in read_metrics(run / "metrics.jsonl")
    ] == [1, 2, 3]
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    train(_layout(2), copy, resume=True)
    np.testing.assert_array_equal(_run(copy)[0].weights, _run(layouts["two_processes"])[0].weights)
