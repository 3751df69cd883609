"""Installed as a user installs it, the commands work from any folder, not only the checkout."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The package built as a wheel and installed into a folder of its own; returns the folder.

    Built from a copy of the checkout, so the build leaves nothing in it.
    """
    tmp = tmp_path_factory.mktemp("installed")
    source = tmp / "source"
    skip = shutil.ignore_patterns(".*", "runs", "data", "build", "*.egg-info", "__pycache__")
    shutil.copytree(ROOT, source, ignore=skip)
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    wheel = tmp / "wheel"
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheel), str(source)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    site = tmp / "site"
    subprocess.run(
        [*pip, "install", "--no-deps", "--target", str(site), *map(str, wheel.glob("*.whl"))],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return site


def _run(site: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    """A console script of the installed copy, run from ``cwd`` (the copy first on the path)."""
    env = {**os.environ, "PYTHONPATH": str(site), "MUJOCO_GL": "egl"}
    return subprocess.run(
        [str(site / "bin" / argv[0]), *argv[1:]],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def test_the_installed_commands_work_from_another_folder(installed: Path, tmp_path: Path) -> None:
    """From an empty folder: the default scene, the shipped networks and the HIRO model load.

    `control goal` and `control servo` on their defaults (the learned policy on the embedded
    mock), `twin capture` of the bundled example scene, `drivers limits`; each imported from
    the installed copy, not the checkout.
    """
    where = _run(installed, tmp_path, "twin", "--help")
    assert where.returncode == 0, where.stderr
    probe = subprocess.run(
        [sys.executable, "-c", "import control, twin; print(control.__file__, twin.__file__)"],
        cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(installed)},
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert probe.stdout.split() == [
        str(installed / "control" / "__init__.py"),
        str(installed / "twin" / "__init__.py"),
    ]
    goal = _run(installed, tmp_path, "control", "goal")
    assert goal.returncode == 0 and "LARM_JOINT5" in goal.stdout, goal.stderr
    servo = _run(installed, tmp_path, "control", "servo", "--out", "servo", "--rerun", "off")
    assert servo.returncode == 0 and "converged" in servo.stdout, servo.stderr
    capture = _run(installed, tmp_path, "twin", "capture", "--out", "cap")
    assert capture.returncode == 0 and (tmp_path / "cap" / "scene.json").is_file(), capture.stderr
    limits = _run(installed, tmp_path, "drivers", "limits")
    assert limits.returncode == 0 and "LARM_JOINT0" in limits.stdout
