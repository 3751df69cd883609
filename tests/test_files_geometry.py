"""The one atomic-write helper and the one rotation toolkit, against their contracts."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.files import replacing, staged_folder, write_json
from perception.geometry import (
    from_rotvec,
    quaternion,
    rectangle,
    rotvec,
    within,
    yaw_matrix,
    yaw_of,
    yaw_quaternion,
)


class _Boom(Exception):
    pass


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "out" / "result.json"
    write_json(path, {"run": 1})
    with pytest.raises(_Boom), replacing(path) as tmp:
        tmp.write_text("half a fi")
        raise _Boom
    assert json.loads(path.read_text()) == {"run": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["result.json"]


def test_a_folder_replaced_whole_or_file_by_file(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "servo.rrd").write_text("kept")
    (out / "ticks.csv").write_text("old")
    with staged_folder(out) as stage:  # file by file: the recording stays
        (stage / "ticks.csv").write_text("new")
    assert (out / "ticks.csv").read_text() == "new" and (out / "servo.rrd").exists()
    with staged_folder(out, whole=True) as stage:  # whole: nothing old survives
        (stage / "a.txt").write_text("a")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]
    with pytest.raises(_Boom), staged_folder(out, whole=True) as stage:
        (stage / "b.txt").write_text("b")
        raise _Boom
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging left behind


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi + 1e-6, math.pi - 1e-6))
def test_yaw_round_trips_and_matches_the_matrix(yaw: float) -> None:
    q = yaw_quaternion(yaw)
    assert yaw_of(q) == pytest.approx(yaw, abs=1e-12)
    c, s = math.cos(yaw), math.sin(yaw)
    np.testing.assert_allclose(yaw_matrix(yaw), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    back = np.asarray(quaternion(yaw_matrix(yaw)))
    np.testing.assert_allclose(back * np.sign(back @ q), q, atol=1e-12)  # q and -q: one turn


def test_yaw_matrices_are_shared_read_only() -> None:
    with pytest.raises(ValueError):
        yaw_matrix(0.3)[0, 0] = 2.0


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_rotation_vectors_are_so3_log_and_exp(v: list[float]) -> None:
    """The same as Pinocchio's log3/exp3 (which they replaced), to 1e-9."""
    v = np.asarray(v)
    np.testing.assert_allclose(from_rotvec(v), pin.exp3(v), atol=1e-12)
    R = pin.exp3(v)
    np.testing.assert_allclose(rotvec(R), pin.log3(R), atol=1e-9)


def test_rectangle_recovers_a_sampled_footprint() -> None:
    """A 60 x 20 mm rectangle turned 30 deg: centre, extents (long first) and yaw."""
    g = np.stack(np.meshgrid(np.linspace(-0.03, 0.03, 61), np.linspace(-0.01, 0.01, 21)), -1)
    xy = g.reshape(-1, 2) @ yaw_matrix(math.radians(30))[:2, :2].T + (0.4, 0.1)
    centre, (long, short), yaw = rectangle(xy)
    np.testing.assert_allclose(centre, (0.4, 0.1), atol=1e-6)
    assert (long, short) == pytest.approx((0.06, 0.02), abs=1e-5)
    assert math.degrees(yaw) == pytest.approx(30.0, abs=0.01)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["disc", "square", "gaussian"]))
def test_a_large_footprint_gives_opencvs_rectangle_of_all_its_points(seed: int, shape: str) -> None:
    """The hull prefilter of large point sets changes nothing in ``minAreaRect``'s answer."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2001, 8000))
    if shape == "disc":
        a, r = rng.random(n) * 2 * np.pi, np.sqrt(rng.random(n))
        xy = np.column_stack([r * np.cos(a), r * np.sin(a)])
    elif shape == "square":
        xy = rng.random((n, 2)) * rng.uniform(0.05, 2.0, 2)
    else:
        xy = rng.normal(size=(n, 2)) * rng.uniform(0.05, 1.0, 2)
    xy = (xy @ yaw_matrix(float(rng.uniform(-3, 3)))[:2, :2].T).astype(np.float32)
    (cx, cy), (w, h), angle = cv2.minAreaRect(xy)
    yaw = math.radians(angle) + (math.pi / 2 if w < h else 0.0)
    centre, size, got_yaw = rectangle(xy)
    np.testing.assert_allclose(centre, (cx, cy), atol=1e-6)
    assert size == pytest.approx((max(w, h), min(w, h)), abs=1e-6)
    assert math.cos(2 * (got_yaw - yaw)) == pytest.approx(1.0, abs=1e-9)


def test_within_matches_numpy_all_over_the_columns() -> None:
    """The column-by-column box test equals ``np.all`` over each row, bounds included."""
    v = np.random.default_rng(3).integers(-3, 4, size=(5000, 3)).astype(float)
    lo, hi = np.array([-1.0, -2.0, 0.0]), np.array([2.0, 1.0, 3.0])
    expected = np.all((v >= lo) & (v <= hi), axis=1)
    np.testing.assert_array_equal(within(v, lo, hi), expected)
    assert 0 < expected.sum() < len(v)


def test_a_whole_folder_swap_killed_between_its_renames_loses_nothing(tmp_path) -> None:
    """Killed between its two renames: the next staging puts the old folder back first.

    So no crash loses the folder, and a finished swap leaves no aside copy behind.
    """
    import os

    from perception.files import staged_folder

    out = tmp_path / "model"
    with staged_folder(out, whole=True) as stage:
        (stage / "weights").write_text("v1")
    os.replace(out, tmp_path / ".model.4242.old")  # what a kill between the renames leaves
    assert not out.exists()
    with pytest.raises(RuntimeError):
        with staged_folder(out, whole=True) as stage:
            (stage / "weights").write_text("v2")
            raise RuntimeError("the second write failed")
    assert (out / "weights").read_text() == "v1"  # put back before staging began
    with staged_folder(out, whole=True) as stage:
        (stage / "weights").write_text("v2")
    assert (out / "weights").read_text() == "v2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_every_rename_is_flushed_to_the_disk(tmp_path, monkeypatch) -> None:
    """The file's bytes are flushed before its rename, the folder holding it after."""
    import os

    import perception.files as files

    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(
        files.os, "fsync", lambda fd: events.append(("fsync", fd)) or real_fsync(fd)
    )
    monkeypatch.setattr(
        files.os, "replace", lambda a, b: events.append(("replace", str(b))) or real_replace(a, b)
    )
    files.write_text(tmp_path / "a.json", "{}")
    kinds = [e[0] for e in events]
    assert kinds == ["fsync", "replace", "fsync"], events
    assert events[1][1] == str(tmp_path / "a.json")
