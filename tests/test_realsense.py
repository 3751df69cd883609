"""The RealSense code path without a camera: recordings made by the SDK's software device."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from perception.pipeline import perceive_frames
from perception.realsense import read_recording, record_frames
from perception.rgbd import FrameError, load_folder

from .conftest import ROOT, run_twin

FIXTURES = ROOT / "fixtures" / "rgbd"


@pytest.mark.parametrize(
    "name", ["single_box", "single_cylinder", "target_obstacles", "touching", "bump_sequence"]
)
def test_recording_plays_back_to_the_folders_scene(tmp_path: Path, name: str) -> None:
    """Fixture -> .db3 -> SDK playback: every frame back, the same scene within 1 mm.

    Box yaw agrees within 0.11 deg (the SDK stores intrinsics as float32, which moves points
    by 1e-8 of their range: enough to move a few across a voxel boundary).
    """
    folder = FIXTURES / name
    frames = load_folder(folder)
    pose = np.asarray(json.loads((folder / "truth.json").read_text())["T_world_camera"])
    played, serial = read_recording(record_frames(frames, tmp_path / f"{name}.db3", "fx1"))
    assert serial == "fx1" and len(played) == len(frames)
    assert all(np.array_equal(a.color, b.color) for a, b in zip(frames, played, strict=True))
    a = {o.id: o for o in perceive_frames(frames, None, "folder", pose).scene.objects}
    b = {o.id: o for o in perceive_frames(played, None, "recording", pose).scene.objects}
    assert a.keys() == b.keys()
    for k, o in a.items():
        assert o.kind == b[k].kind
        assert np.abs(np.subtract(o.position, b[k].position)).max() < 0.001
        assert np.abs(np.subtract(o.extents, b[k].extents)).max() < 0.001
        if o.kind == "box":
            dyaw = (np.degrees(o.yaw - b[k].yaw) + 90) % 180 - 90
            assert abs(dyaw) < 0.11, (k, dyaw)


def test_capture_from_a_recording_end_to_end(tmp_path: Path) -> None:
    """`twin record --rgbd` then `twin capture --recording`: the twin's files and the overlay."""
    rec = tmp_path / "box.db3"
    proc = run_twin("record", "--rgbd", str(FIXTURES / "single_box"), "--out", str(rec))
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "cap"
    proc = run_twin("capture", "--recording", str(rec), "--out", str(out), "--rerun", "off")
    assert proc.returncode == 0, proc.stderr
    for name in ("scene.json", "goal.png", "overlay.png", "perception.json"):
        assert (out / name).is_file(), name
    assert json.loads((out / "perception.json").read_text())["serial"] == "software"


def test_no_camera_connected_is_one_line_exit_2(tmp_path: Path) -> None:
    """No RealSense here: `twin capture --realsense` says so in one line, exit 2."""
    proc = run_twin("capture", "--realsense", "--out", str(tmp_path / "live"))
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: no RealSense camera connected"
    assert not (tmp_path / "live").exists()
    proc = run_twin("record", "--out", str(tmp_path / "x.db3"), "--seconds", "1")
    assert proc.returncode == 2 and "no RealSense camera connected" in proc.stderr


def test_bad_recordings_name_the_file(tmp_path: Path) -> None:
    """A missing file, a wrong suffix and a file that is no recording each name the path."""
    with pytest.raises(FrameError, match="missing"):
        read_recording(tmp_path / "none.db3")
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"not a bag")
    with pytest.raises(FrameError, match=str(junk)):
        read_recording(junk)
    (tmp_path / "x.mp4").write_bytes(b"")
    with pytest.raises(FrameError, match=r"x\.mp4: a recording ends in \.db3 or \.bag"):
        read_recording(tmp_path / "x.mp4")


def _crash(path: Path, filtered: bool) -> None:
    """Stands in for an SDK playback that takes its process down (leaves a mark first)."""
    (path.parent / f"attempt-{os.getpid()}").touch()
    os.kill(os.getpid(), signal.SIGKILL)  # no handler runs, as in a segfault of the SDK


def test_an_sdk_crash_in_playback_is_one_line_not_the_callers_end(tmp_path, monkeypatch) -> None:
    """Playback runs in a child process: a crashing SDK is retried, then named, never fatal."""
    from perception import realsense

    monkeypatch.setattr(realsense, "_play", _crash)
    rec = tmp_path / "x.db3"
    rec.write_bytes(b"\0" * 64)
    with pytest.raises(FrameError, match=r"x\.db3: the RealSense SDK crashed reading it \(3"):
        realsense.read_recording(rec)
    assert len(list(tmp_path.glob("attempt-*"))) == realsense.PLAYBACK_ATTEMPTS


@pytest.mark.parametrize("only", ["depth", "color"])
def test_a_recording_of_one_stream_is_one_line(tmp_path: Path, only: str) -> None:
    """A recording with colour alone or depth alone: one line naming the file and the stream."""
    import gc

    import numpy as np
    import pyrealsense2 as rs

    path = tmp_path / f"{only}.db3"
    stream = rs.stream.depth if only == "depth" else rs.stream.color
    fmt, bpp = (rs.format.z16, 2) if only == "depth" else (rs.format.rgb8, 3)

    def record() -> None:
        device = rs.software_device()
        device.register_info(rs.camera_info.serial_number, "software")
        sensor = device.add_sensor(only)
        intr = rs.intrinsics()
        intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = 64, 48, 50, 50, 32, 24
        intr.model = rs.distortion.none
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps = stream, 0, 0, 64, 48, 30
        vs.bpp, vs.fmt, vs.intrinsics = bpp, fmt, intr
        prof = sensor.add_video_stream(vs)
        if only == "depth":
            sensor.add_read_only_option(rs.option.depth_units, 0.001)
        recorder = rs.recorder(str(path), device)
        sync = rs.syncer()
        sensor.open(prof)
        sensor.start(sync)
        img = np.zeros(
            (48, 64) if only == "depth" else (48, 64, 3), np.uint16 if bpp == 2 else np.uint8
        )
        for i in range(3):
            sw = rs.software_video_frame()
            sw.pixels, sw.bpp, sw.stride = img, bpp, 64 * bpp
            sw.timestamp, sw.domain, sw.frame_number = i * 33.3, rs.timestamp_domain.system_time, i
            sw.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(sw)
        sensor.stop()
        sensor.close()
        del recorder

    record()
    gc.collect()
    with pytest.raises(FrameError) as err:
        read_recording(path)
    missing = "color" if only == "depth" else "depth"
    assert str(err.value) == f"{path}: has no {missing} stream (depth and colour needed)"


def test_capture_with_another_cameras_calibration_is_refused(tmp_path: Path) -> None:
    """A recording of camera 111 with camera 222's calibration: one line naming both, exit 2."""
    import datetime as dt

    from perception.calibration import Calibration, save_calibration

    folder = FIXTURES / "target_obstacles"
    frames = load_folder(folder)
    pose = json.loads((folder / "truth.json").read_text())["T_world_camera"]
    recording = record_frames(frames, tmp_path / "table.db3", "111111111111")
    calibration = tmp_path / "calibration.json"
    camera = frames[0].camera.model_copy(update={"T_world_camera": pose})
    save_calibration(
        Calibration(
            method="table",
            camera=camera,
            serial="222222222222",
            residual_mm=0.3,
            residual_deg=0.02,
            reprojection_px=0.1,
            frames=1,
            date=dt.datetime.now(dt.UTC),
        ),  # fmt: skip
        calibration,
    )
    proc = run_twin(
        "capture", "--recording", str(recording), "--calibration", str(calibration),
        "--out", str(tmp_path / "cap"),
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "camera 111111111111, the calibration is of camera 2222" in lines[0]
    assert not (tmp_path / "cap").exists()
