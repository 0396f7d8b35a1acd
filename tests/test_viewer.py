"""`hopper-mjx view`: the episode it shows is the native evaluation's, recorded offscreen or handed to
a viewer (here a stand-in for the window, which needs a display this machine has not got)."""

from __future__ import annotations

from pathlib import Path

import imageio_ffmpeg
import mujoco
import pytest

from hopper_mjx import cli
from hopper_mjx.viewer import watch

SHIPPED = Path(__file__).resolve().parent.parent / "policies" / "paper.npz"


class FakeViewer:
    """What `mujoco.viewer.launch_passive` returns, as far as `LiveView` uses it."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, open_for: int):
        self.model, self.data, self.open_for = model, data, open_for
        self.syncs, self.times, self.closed = 0, [], False

    def sync(self) -> None:
        self.syncs += 1
        self.times.append(self.data.time)

    def is_running(self) -> bool:
        return self.syncs < self.open_for

    def close(self) -> None:
        self.closed = True


def test_record_writes_the_episode_as_an_mp4(tmp_path, capsys) -> None:
    path = tmp_path / "episode.mp4"
    assert cli.main(["view", "--policy", str(SHIPPED), "--seconds", "0.2", "--record", str(path)]) == 0
    assert "stood 0.20 s" in capsys.readouterr().out
    video = imageio_ffmpeg.read_frames(str(path))
    meta = next(video)
    assert tuple(meta["size"]) == (640, 480) and meta["fps"] == 50
    assert sum(1 for _ in video) == 11  # the start and every 20 ms of 0.2 s


def test_record_beside_a_users_file_of_the_same_name(tmp_path, capsys) -> None:
    """A video named like a file the user made goes beside it, and the command says where."""
    path = tmp_path / "episode.mp4"
    path.write_bytes(b"my own video")
    assert cli.main(["view", "--policy", str(SHIPPED), "--seconds", "0.02", "--record", str(path)]) == 0
    captured = capsys.readouterr()
    beside = tmp_path / "episode.1.mp4"
    assert f"video in {beside}" in captured.out
    assert f"{path} was not written by hopper-mjx; left as it is, wrote {beside}" in captured.err
    assert path.read_bytes() == b"my own video"
    assert next(imageio_ffmpeg.read_frames(str(beside)))["fps"] == 50


@pytest.mark.parametrize("open_for", [1000, 10])
def test_the_viewer_follows_the_episode_until_it_ends_or_is_closed(open_for: int) -> None:
    """Synced after every 1 ms control step on the episode's own MjData, in real time; closing the
    window (is_running False) ends the episode there."""
    viewers = []

    def launch(model, data):
        viewers.append(FakeViewer(model, data, open_for))
        return viewers[0]

    stood, _ = watch(SHIPPED, seconds=0.05, launch=launch)
    (viewer,) = viewers
    steps = min(open_for, 51)
    assert viewer.syncs == steps and viewer.closed
    assert viewer.times == pytest.approx([0.001 * i for i in range(steps)])
    assert stood == pytest.approx(0.05 if open_for > 51 else 0.009)
    assert viewer.model.nu == 8
