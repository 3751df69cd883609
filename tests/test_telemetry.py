"""Telemetry: a servo run's .rrd holds the whole story, one row per iteration, and verifies."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from twin.robot import ARM_JOINTS
from twin.telemetry import WRIST_IMAGE

from .conftest import ROOT, run_control


@pytest.fixture(scope="module")
def servo_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("servo") / "run"
    proc = run_control("servo", "--driver", "mock", "--policy", "oracle", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def _chunks(path: Path) -> dict[str, list]:
    by_entity: dict[str, list] = {}
    for ch in RrdReader(str(path)).stream().collect().stream():
        by_entity.setdefault(ch.entity_path, []).append(ch)
    return by_entity


def test_saved_rrd_holds_the_expected_entities(servo_run: Path) -> None:
    """Table, target, robot links, wrist and goal images, avoid map and plots are all there."""
    ents = _chunks(servo_run / "servo.rrd")
    cam = WRIST_IMAGE.removesuffix("/image")
    for path in (
        "/world/table/table",
        "/world/scene/objects/target/target",
        "/world/scene/objects/target/cross_x",
        f"{WRIST_IMAGE}",
        f"{WRIST_IMAGE}/rgb",
        f"{cam}/avoid/points",
        f"{cam}/avoid/arrows",
        "/goal/rgb",
        "/control/joints",
        "/control/error",
        "/control/status",
    ):
        assert path in ents, path
    links = [e for e in ents if e.endswith("LARM_JOINT3_Link")]
    assert links, "robot links missing"


def test_one_row_per_iteration_and_joints_equal_the_csv(servo_run: Path) -> None:
    """/control/joints has one row per tick, and its measured angles are the CSV's."""
    rows = list(csv.DictReader((servo_run / "ticks.csv").open()))
    batches = [c.to_record_batch() for c in _chunks(servo_run / "servo.rrd")["/control/joints"]]
    ticks, values = [], []
    for rb in batches:
        if "tick" not in rb.schema.names:
            continue  # the static series names
        ticks += rb.column("tick").to_pylist()
        values += rb.column("Scalars:scalars").to_pylist()
    order = np.argsort(ticks)
    assert sorted(ticks) == list(range(len(rows)))
    q_rrd = np.array([values[i] for i in order])[:, :6]
    q_csv = np.array([[float(r[f"q_{n}"]) for n in ARM_JOINTS] for r in rows])
    np.testing.assert_allclose(q_rrd, q_csv, atol=1e-12)


def test_rerun_rrd_verify_passes(servo_run: Path) -> None:
    """The rerun CLI's own check accepts the file."""
    exe = Path(sys.executable).parent / "rerun"
    proc = subprocess.run(
        [str(exe), "rrd", "verify", str(servo_run / "servo.rrd")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr


def test_off_writes_no_rrd_and_spawn_without_a_display_refuses(tmp_path: Path) -> None:
    """--rerun off leaves no .rrd; --rerun spawn on a headless machine fails at once."""
    out = tmp_path / "off"
    assert (
        run_control("servo", "--policy", "oracle", "--out", str(out), "--rerun", "off").returncode
        == 0
    )
    assert not list(out.glob("*.rrd"))
    env = {k: "" for k in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = run_control("servo", "--out", str(tmp_path / "spawn"), "--rerun", "spawn", env=env)
    assert proc.returncode == 2 and "needs a display" in proc.stderr
    assert not (tmp_path / "spawn").exists()


def test_capture_writes_an_rrd_with_the_rgbd_frame(tmp_path: Path) -> None:
    """Twin capture --rgbd saves capture.rrd with the RGBD frame under its pinhole."""
    out = tmp_path / "cap"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "twin.cli",
            "capture",
            "--rgbd",
            "fixtures/rgbd/single_box",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        text=True,
        capture_output=True,
        timeout=120,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 0, proc.stderr
    ents = _chunks(out / "capture.rrd")
    for path in (
        "/world/rgbd_camera",
        "/world/rgbd_camera/image",
        "/world/rgbd_camera/image/rgb",
        "/world/rgbd_camera/image/depth",
        "/goal/rgb",
        f"{WRIST_IMAGE}/rgb",
    ):
        assert path in ents, path


def test_flush_returns_once_every_submitted_call_ran_even_after_a_failure(tmp_path: Path) -> None:
    """flush() waits for the worker (the bench's paced mock relies on it), and never hangs."""
    from twin.telemetry import telemetry_session

    done: list[int] = []

    def slow(i: int) -> None:
        time.sleep(0.01)
        done.append(i)

    def fail() -> None:
        raise RuntimeError("rerun refused")

    with pytest.raises(Exception, match="rerun refused"):
        with telemetry_session("save", tmp_path / "run", "flush") as tel:
            for i in range(5):
                tel.submit(slow, i)
            tel.flush()
            assert done == [0, 1, 2, 3, 4]
            tel.submit(fail)
            tel.submit(slow, 5)
            tel.flush()  # the failed call and the one skipped after it are both done with
            assert done == [0, 1, 2, 3, 4] and len(tel.worker_ms) == 6
