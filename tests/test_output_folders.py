"""Nothing a user made is ever lost: every verb against output folders that hold other files, and every
write site against a disk that refuses the write.

Each verb meets five folders (missing, empty, holding a user's files, holding a run, holding a run
and a user's files) in each of its modes; afterwards the user's files are byte-identical, and the
command exited 0, or 2 with one line. A refused command leaves the whole folder as it was."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import numpy as np
import orbax.checkpoint as ocp
import pytest
from conftest import TINY, learning_columns

from hopper_mjx import cli, files
from hopper_mjx.config import to_dict
from hopper_mjx.policy import load_policy
from hopper_mjx.run_folder import LOCK, RunFolder, read_metrics

STATES = ("missing", "empty", "foreign", "run", "run+foreign")
FOREIGN = {"mydata/thesis.tex": b"\\section{Results}\n", "notes.txt": b"keep me\n", "config.yaml": b"a: 1\n"}

TRAIN_EXIT = {
    ("missing", "plain"): 0,
    ("missing", "resume"): 2,
    ("missing", "overwrite"): 0,
    ("empty", "plain"): 0,
    ("empty", "resume"): 2,
    ("empty", "overwrite"): 0,
    ("foreign", "plain"): 2,
    ("foreign", "resume"): 2,
    ("foreign", "overwrite"): 2,
    ("run", "plain"): 2,
    ("run", "resume"): 0,
    ("run", "overwrite"): 0,
    ("run+foreign", "plain"): 2,
    ("run+foreign", "resume"): 0,
    ("run+foreign", "overwrite"): 2,
}
"""What `train` does with each folder and mode: a run is resumed or replaced; a user's files are never
written among or deleted, so --overwrite refuses a run that shares its folder with them (a resume
writes only the run's own files, so it continues one)."""


def _make(state: str, path: Path, run: Path) -> None:
    if state == "missing":
        return
    path.mkdir(parents=True)
    if "run" in state:
        shutil.copytree(run, path, dirs_exist_ok=True)
    if "foreign" in state:
        for name, content in FOREIGN.items():
            (path / name).parent.mkdir(exist_ok=True)
            (path / name).write_bytes(content)


def _snapshot(path: Path) -> dict[str, bytes]:
    if not path.exists():
        return {}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def _foreign(path: Path) -> dict[str, bytes]:
    return {name: (path / name).read_bytes() for name in FOREIGN if (path / name).exists()}


def _outcome(capsys: pytest.CaptureFixture[str], code: int, expected: int) -> str:
    """The command's stderr, checked: the expected exit code, no traceback, and when it failed one line
    saying why: all it printed when refused (2) before anything ran, its last line otherwise (1)."""
    err = capsys.readouterr().err
    assert code == expected, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    lines = err.strip().splitlines()
    if code == 2:
        assert len(lines) == 1 and err.startswith("hopper-mjx: "), err
    if code == 1:  # after the status lines of a run that had started
        assert lines[-1].startswith("hopper-mjx: ") and "warning" not in lines[-1], err
    return err


def _config(tmp_path: Path) -> str:
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(to_dict(TINY)))
    return str(path)


@pytest.mark.parametrize(("state", "mode"), list(TRAIN_EXIT))
def test_train_writes_only_where_no_users_file_is(uninterrupted, tmp_path, capsys, state, mode) -> None:
    out = tmp_path / "out"
    _make(state, out, uninterrupted[0])
    before = _snapshot(out)
    args = ["train", "--config", _config(tmp_path), "--out", str(out)]
    flags = {"plain": [], "resume": ["--resume"], "overwrite": ["--overwrite"]}[mode]
    _outcome(capsys, cli.main([*args, *flags]), TRAIN_EXIT[state, mode])
    if "foreign" in state:
        assert _foreign(out) == FOREIGN
    if TRAIN_EXIT[state, mode] == 2:
        assert _snapshot(out) == before  # nothing written, nothing deleted
        assert not out.exists() or out.is_dir()
        return
    assert learning_columns(read_metrics(out / "metrics.jsonl")) == learning_columns(uninterrupted[1])
    assert not (out / LOCK).exists()


def test_overwrite_deletes_only_the_runs_own_files(uninterrupted, tmp_path, capsys) -> None:
    """A run folder with a stray temporary of an interrupted write and a stale lock: --overwrite
    deletes those and the run's files, and starts over."""
    out = tmp_path / "out"
    _make("run", out, uninterrupted[0])
    (out / files.temporary_name(out / "policy_best.npz")).write_bytes(b"half")
    (out / LOCK).write_text('{"pid": 999999999, "host": "gone"}\n')
    code = cli.main(["train", "--config", _config(tmp_path), "--out", str(out), "--overwrite"])
    err = _outcome(capsys, code, 0)
    assert f"--overwrite: deleting the run's files in {out}" in err
    assert "taking over the lock of pid 999999999 on gone" in err
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [
            "config.json",
            "metrics.jsonl",
            "checkpoints",
            "policy_final.npz",
            "policy_best.npz",
            "learning_curve.png",
        ]
    )


def test_a_folder_named_config_json_of_another_tool_is_not_a_run(tmp_path, capsys) -> None:
    """A folder whose config.json is not a hopper-mjx config holds no run: nothing is deleted."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "config.json").write_text('{"learning_rate": 0.1}')
    code = cli.main(["train", "--config", _config(tmp_path), "--out", str(out), "--overwrite"])
    err = _outcome(capsys, code, 2)
    assert "holds no run" in err and "learning_rate" in err
    assert (out / "config.json").read_text() == '{"learning_rate": 0.1}'


@pytest.mark.parametrize("state", STATES)
def test_export_writes_only_into_a_run(uninterrupted, tmp_path, capsys, state) -> None:
    out = tmp_path / "out"
    _make(state, out, uninterrupted[0])
    before = _snapshot(out)
    expected = 0 if "run" in state else 2
    _outcome(capsys, cli.main(["export", str(out)]), expected)
    if "foreign" in state:
        assert _foreign(out) == FOREIGN
    if expected == 2:
        assert _snapshot(out) == before
    else:
        exported, _ = load_policy(out / "policy_final.npz")
        reference, _ = load_policy(uninterrupted[0] / "policy_final.npz")
        np.testing.assert_array_equal(exported.weights, reference.weights)


@pytest.mark.parametrize("state", STATES)
def test_plot_redraws_a_runs_own_figure_only(uninterrupted, tmp_path, capsys, state) -> None:
    out = tmp_path / "out"
    _make(state, out, uninterrupted[0])
    before = _snapshot(out)
    expected = 0 if "run" in state else 2
    _outcome(capsys, cli.main(["plot", str(out)]), expected)
    if "foreign" in state:
        assert _foreign(out) == FOREIGN
    changed = {k for k in _snapshot(out) if _snapshot(out)[k] != before.get(k)}
    assert changed <= {"learning_curve.png"}


def test_plot_out_beside_a_users_file_of_the_same_name(uninterrupted, tmp_path, capsys) -> None:
    """A user's figure of the name `--out` gives is kept; the plot goes beside it and the command says
    where. Run again, it replaces its own figure, not the user's."""
    figures = tmp_path / "figures"
    figures.mkdir()
    (figures / "curve.png").write_bytes(b"my figure")
    for _ in range(2):
        code = cli.main(["plot", str(uninterrupted[0]), "--out", str(figures / "curve.png")])
        err = _outcome(capsys, code, 0)
        assert f"{figures / 'curve.png'} was not written by hopper-mjx; left as it is" in err
        assert (figures / "curve.png").read_bytes() == b"my figure"
    assert sorted(p.name for p in figures.iterdir()) == [files.Outputs.MANIFEST, "curve.1.png", "curve.png"]


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sweep_file") / "sweep.json"
    path.write_text(json.dumps({"base": to_dict(TINY), "seeds": [TINY.seed]}))
    return path


@pytest.fixture(scope="module")
def finished_sweep(sweep_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("finished_sweep") / "sweep"
    assert cli.main(["sweep", str(sweep_file), "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("state", STATES)
def test_sweep_writes_only_where_no_users_file_is(
    finished_sweep, sweep_file, tmp_path, capsys, state
) -> None:
    """ "run" here is a folder holding a finished sweep: run again, it skips its run."""
    capsys.readouterr()
    out = tmp_path / "out"
    _make(state, out, finished_sweep)
    before = _snapshot(out)
    expected = 2 if "foreign" in state else 0
    _outcome(capsys, cli.main(["sweep", str(sweep_file), "--out", str(out)]), expected)
    if "foreign" in state:
        assert _foreign(out) == FOREIGN
    if expected == 2:
        assert _snapshot(out) == before
    else:
        assert (out / "summary.csv").read_text() == (finished_sweep / "summary.csv").read_text()


# --- one writer per run folder --------------------------------------------------------------------------


def test_a_held_lock_refuses_a_second_writer_naming_the_holder(uninterrupted, tmp_path, capsys) -> None:
    """A live process holds the lock (this test's own pid stands in for it in a lock that another open
    file description holds): train, resume, overwrite and export all exit 2 naming it, writing nothing."""
    import fcntl

    out = tmp_path / "out"
    _make("run", out, uninterrupted[0])
    holder = os.open(out / LOCK, os.O_RDWR | os.O_CREAT)
    os.write(holder, json.dumps({"pid": 4242, "host": "node7", "since": "2026-12-22 10:00:00"}).encode())
    fcntl.flock(holder, fcntl.LOCK_EX)
    before = _snapshot(out)
    config = _config(tmp_path)
    try:
        for args in (["--resume"], ["--overwrite"]):
            err = _outcome(capsys, cli.main(["train", "--config", config, "--out", str(out), *args]), 2)
            assert "is being written by pid 4242 on node7 (since 2026-12-22 10:00:00)" in err
        err = _outcome(capsys, cli.main(["export", str(out)]), 2)
        assert "pid 4242 on node7" in err
        assert _snapshot(out) == before
    finally:
        os.close(holder)


# --- a disk that refuses a write --------------------------------------------------------------------------

SITES = (
    "config.json",
    "metrics.jsonl",
    "checkpoint",
    "policy_best.npz",
    "policy_final.npz",
    "learning_curve.png",
)


def _refuse(monkeypatch: pytest.MonkeyPatch, site: str, code: int) -> str:
    """Make the disk refuse the write at `site` with OSError `code`: a metrics row from iteration 3 on,
    a checkpoint from step 4 on, any other file the first time it is written; returns the path (in
    the run folder) that the message must name."""
    if site == "checkpoint":
        save = ocp.CheckpointManager.save

        def refused_save(self, step, *args, **kwargs):
            if step >= 4:  # how tensorstore reports the OS's refusal (seen with a full tmpfs)
                raise ValueError(f"RESOURCE_EXHAUSTED: Failed writing ... [os_error_code='{code}']")
            return save(self, step, *args, **kwargs)

        monkeypatch.setattr(ocp.CheckpointManager, "save", refused_save)
        return "checkpoints/4"
    if site == "metrics.jsonl":
        open_metrics = RunFolder.open_metrics

        class RefusingFile:
            def __init__(self, f):
                self.f = f

            def write(self, text: str) -> int:
                if json.loads(text)["iteration"] >= 3:
                    self.f.write(text[: len(text) // 2])  # a torn row reaches the disk
                    self.f.flush()
                    raise OSError(code, os.strerror(code))
                return self.f.write(text)

            def flush(self) -> None:
                self.f.flush()

            def close(self) -> None:
                self.f.close()

        def refusing_open(self, rows):
            open_metrics(self, rows)
            self._metrics = RefusingFile(self._metrics)

        monkeypatch.setattr(RunFolder, "open_metrics", refusing_open)
        return "metrics.jsonl"
    replace = Path.replace

    def refused_replace(self, target):
        if Path(target).name == site:
            raise OSError(code, os.strerror(code), str(self))
        return replace(self, target)

    monkeypatch.setattr(Path, "replace", refused_replace)
    return site


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES], ids=["ENOSPC", "EACCES"])
@pytest.mark.parametrize("site", SITES)
def test_a_refused_write_fails_in_one_line_and_the_run_resumes_to_the_same_w(
    uninterrupted, tmp_path, capsys, monkeypatch, site, code
) -> None:
    out = tmp_path / "out"
    config = _config(tmp_path)
    with monkeypatch.context() as patch:
        named = _refuse(patch, site, code)
        err = _outcome(capsys, cli.main(["train", "--config", config, "--out", str(out)]), 1)
    assert f"{out / named}: {os.strerror(code)}" in err, err
    assert not (out / LOCK).exists()
    assert not [p for p in out.iterdir() if files.is_temporary(p.name)]
    again = ["--resume"] if (out / "config.json").exists() else []
    _outcome(capsys, cli.main(["train", "--config", config, "--out", str(out), *again]), 0)
    assert learning_columns(read_metrics(out / "metrics.jsonl")) == learning_columns(uninterrupted[1])
    for name in ("policy_final.npz", "policy_best.npz"):
        np.testing.assert_array_equal(
            load_policy(out / name)[0].weights, load_policy(uninterrupted[0] / name)[0].weights
        )


def test_evaluation_outputs_never_replace_a_file_they_did_not_write(tmp_path) -> None:
    """Outputs: a free name is written; its own unchanged file is replaced; a user's file, or its own
    file edited since, is kept and the new one goes beside it."""
    out = files.Outputs(tmp_path / "eval")
    assert out.write_text("heights.csv", "a") == tmp_path / "eval" / "heights.csv"
    assert out.write_text("heights.csv", "b") == tmp_path / "eval" / "heights.csv"
    (tmp_path / "eval" / "heights.csv").write_text("edited by hand")
    assert out.write_text("heights.csv", "c") == tmp_path / "eval" / "heights.1.csv"
    (tmp_path / "eval" / "push.png").write_text("user's")
    assert out.write_text("push.png", "d") == tmp_path / "eval" / "push.1.png"
    assert out.write_text("push.png", "e") == tmp_path / "eval" / "push.1.png"
    assert (tmp_path / "eval" / "heights.csv").read_text() == "edited by hand"
    assert (tmp_path / "eval" / "push.png").read_text() == "user's"
