"""A wheel of the project carries what the installed package reads: every subpackage and the MJCF.

The README's commands install in editable mode, which reads the checkout; `pip install .` or
`pip install git+...` builds a wheel instead, and a file left out of it fails only there."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import mujoco

ROOT = Path(__file__).resolve().parent.parent


def test_a_wheel_holds_every_subpackage_and_the_model_it_loads(tmp_path: Path) -> None:
    # Built from a copy of the files git sees, since setuptools writes build/ into the tree it builds.
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    ).stdout.split()
    source = tmp_path / "source"
    for name in listed:
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    built = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--quiet",
            "--wheel-dir",
            str(tmp_path),
            str(source),
        ],
        capture_output=True,
        text=True,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = tmp_path.glob("hopper_mjx-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        sources = {name for name in listed if name.startswith("hopper_mjx/") and name.endswith(".py")}
        assert sources <= names, sorted(sources - names)
        assert (ROOT / "assets" / "hopper.xml").read_bytes() == archive.read("hopper_mjx/assets/hopper.xml")
        archive.extractall(site)

    # Installed: the package alone on the path, with no checkout beside it.
    probe = (
        "import hopper_mjx.env as e, hopper_mjx.evaluate, mujoco;"
        "m = mujoco.MjModel.from_xml_path(str(e.MODEL_PATH));"
        "print(e.MODEL_PATH, m.ntendon)"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", probe],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(site)},
    )
    assert loaded.returncode == 0, loaded.stderr
    path, tendons = loaded.stdout.split()
    assert Path(path) == site / "hopper_mjx" / "assets" / "hopper.xml"
    assert int(tendons) == mujoco.MjModel.from_xml_path(str(ROOT / "assets" / "hopper.xml")).ntendon
