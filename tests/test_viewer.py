"""`hopper-mjx view`: the episode it shows is the native evaluation's, recorded offscreen or handed to
a viewer (here a stand-in for the window, which needs a display this machine has not got)."""

from __future__ import annotations

from pathlib import Path

import imageio_ffmpeg
import mujoco
import numpy as np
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


def test_a_hop_policy_is_watched_holding_the_command_it_is_given() -> None:
    """With `command`, every hop of the watched episode asks for it: the foot leaves the floor about
    high (more than 10 mm up and down for a 24 mm command), and the viewer sees those flights."""
    hop = SHIPPED.parent / "hop.npz"
    foot_z: list[float] = []

    def launch(model: mujoco.MjModel, data: mujoco.MjData) -> FakeViewer:
        viewer = FakeViewer(model, data, 10**9)
        foot = model.site("n4").id
        viewer.sync = lambda: foot_z.append(float(data.site_xpos[foot, 2]))  # type: ignore[method-assign]
        return viewer

    stood, _ = watch(hop, seconds=3.5, launch=launch, command=(0.024, 0.0, 0.0))
    assert stood == pytest.approx(3.5)
    late = np.array(foot_z[len(foot_z) // 2 :])  # the second half: hops, past the drop and the settling
    assert late.max() - late.min() > 0.01


@pytest.mark.parametrize(
    ("policy", "command", "message"),
    [
        ("hop.npz", ["-1"], "an apex >= 0"),
        ("hop.npz", ["20", "5"], "then optionally dx dy"),
        ("paper.npz", ["20"], "a command is for a policy of the hop task"),
    ],
)
def test_view_refuses_a_bad_command(policy: str, command: list[str], message: str, capsys) -> None:
    path = SHIPPED.parent / policy
    assert cli.main(["view", "--policy", str(path), "--seconds", "0.1", "--command", *command]) == 2
    assert message in capsys.readouterr().err
