"""Perception of a cluttered table against the simulated cell's ground truth.

The cell (`cell/`) builds its own world apart from the twin, lets its physics settle, and
renders it through its D400 sensor model at 1280x720. Perception gets the camera's pose and
the robot's self-filter, as after a calibration, and never the world: each object's pose and
size come from the cell's physics.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cell.camera import snapshot
from cell.world import Cell, WorldSpec
from perception.clusters import inside
from perception.pipeline import perceive_frames
from perception.primitives import Fit
from perception.rgbd import load_folder
from twin.cell_camera import robot_mask

#: Two boxes touching, a can standing on a tin, an open mug, a bottle, a toy aeroplane and
#: the white target, on the cell's default table, seen by its default camera.
WORLD = {
    "objects": [
        {"id": "target", "shape": "box", "size": [0.05, 0.07, 0.04], "position": [0.40, 0.12],
         "yaw_deg": 15, "rgba": [0.95, 0.95, 0.95, 1]},
        {"id": "low", "shape": "box", "size": [0.06, 0.05, 0.05], "position": [0.40, -0.15],
         "rgba": [0.2, 0.4, 0.8, 1]},
        {"id": "high", "shape": "box", "size": [0.05, 0.05, 0.08], "position": [0.345, -0.15],
         "rgba": [0.8, 0.5, 0.2, 1]},
        {"id": "tin", "shape": "cylinder", "radius": 0.045, "height": 0.035,
         "position": [0.26, 0.02], "rgba": [0.6, 0.6, 0.2, 1]},
        {"id": "can", "shape": "cylinder", "radius": 0.03, "height": 0.08,
         "position": [0.26, 0.02], "on": "tin", "rgba": [0.7, 0.1, 0.1, 1]},
        {"id": "mug", "shape": "mug", "radius": 0.04, "height": 0.09, "position": [0.50, 0.30],
         "rgba": [0.3, 0.7, 0.3, 1]},
        {"id": "bottle", "shape": "bottle", "radius": 0.03, "height": 0.16,
         "position": [0.28, 0.33], "rgba": [0.2, 0.5, 0.5, 1]},
        {"id": "toy", "shape": "toy", "size": [0.12, 0.16, 0.06], "position": [0.56, -0.02],
         "rgba": [0.1, 0.6, 0.7, 1]},
    ]
}  # fmt: skip
KIND = {"target": "box", "low": "box", "high": "box", "toy": "box"}


def _yaw(quat: np.ndarray) -> float:
    return float(Rotation.from_quat(quat, scalar_first=True).as_euler("zyx")[0])


def _box_error(f: Fit, size, yaw: float) -> tuple[float, float]:
    """Largest extent error [m] and yaw error [deg] of a box fit, either side along x."""
    best = (math.inf, math.inf)
    for swap in (False, True):
        want = (size[1], size[0]) if swap else (size[0], size[1])
        err = math.degrees(f.yaw - yaw - (math.pi / 2 if swap else 0.0))
        period = 90.0 if abs(size[0] - size[1]) < 0.005 else 180.0
        err = abs((err + period / 2) % period - period / 2)
        mm = float(np.abs(np.subtract(f.size, (*want, size[2]))).max())
        best = min(best, (mm, err), key=lambda e: (e[1] > 3.0, e[0]))
    return best


@pytest.fixture(scope="module")
def seen(tmp_path_factory) -> tuple[Cell, list[Fit]]:
    """The world at rest, perceived from one cell frame (pose and self-filter given)."""
    cell = Cell(WorldSpec.model_validate(WORLD))
    for _ in range(500):  # 0.5 s: everything settles onto what it stands on
        cell.step(cell.arm_q)
    out: Path = tmp_path_factory.mktemp("clutter")
    pose = snapshot(cell, out, tell_pose=True)
    (frame,) = load_folder(out)
    exclude = robot_mask(frame.depth, frame.camera, pose, None)
    return cell, perceive_frames([frame], exclude=exclude).fits


def _match(cell: Cell, fits: list[Fit]) -> dict[str, Fit]:
    """Each object's fit: the one whose centre is nearest its true centre, in 3-D."""
    out = {}
    for o in WORLD["objects"]:
        centre = cell.pose(o["id"])[:3]
        out[o["id"]] = min(fits, key=lambda f: float(np.linalg.norm(f.center - centre)))
    return out


def test_every_object_of_the_clutter_is_one_fit(seen) -> None:
    """Eight objects, eight fits, each object's nearest fit its own (the stack split in two)."""
    cell, fits = seen
    matched = _match(cell, fits)
    assert len(fits) == len(WORLD["objects"])
    assert len({id(f) for f in matched.values()}) == len(fits)


@pytest.mark.parametrize("oid", ["target", "low", "high", "tin", "can", "mug", "bottle"])
def test_each_primitive_object_fits_within_5_mm_and_3_deg(seen, oid: str) -> None:
    """Boxes as boxes, the tin, the can on it, the mug and the bottle as cylinders.

    Centre (3-D) and every extent within 5 mm of the world's; a box's yaw within 3 deg. The
    can stands on the tin: its base is the tin's top, not the table.
    """
    cell, fits = seen
    f = _match(cell, fits)[oid]
    spec = WorldSpec.model_validate(WORLD).objects[[o["id"] for o in WORLD["objects"]].index(oid)]
    truth = cell.pose(oid)
    assert f.made == "primitive" and f.kind == KIND.get(oid, "cylinder"), f
    assert np.linalg.norm(f.center - truth[:3]) <= 0.005, (f.center, truth[:3])
    size = spec.extents()
    if f.kind == "box":
        mm, deg = _box_error(f, size, _yaw(truth[3:]))
        assert mm <= 0.005 and deg <= 3.0, (f.size, size, deg)
    else:
        assert abs(f.size[0] - size[0]) <= 0.005 and abs(f.size[2] - size[2]) <= 0.005, f.size


def test_the_toy_is_one_envelope_of_itself(seen) -> None:
    """The aeroplane is no box or cylinder: one envelope that holds all of it and nothing else.

    Its wing tips, nose and tail (the world's geometry, a tenth in) lie inside the envelope's
    footprint, up to its top; no other object's centre does.
    """
    cell, fits = seen
    f = _match(cell, fits)["toy"]
    assert f.made == "envelope"
    x, y, _ = cell.pose("toy")[:3]
    length, span, tall = 0.12, 0.16, 0.06
    ends = np.array([[length / 2, 0], [-length / 2, 0], [0.1 * length, span / 2],
                     [0.1 * length, -span / 2]]) * 0.9 + (x, y)  # fmt: skip
    assert inside(ends, f.center[:2], f.yaw, f.size[:2], 0.0).all()
    assert f.center[2] + f.size[2] / 2 >= cell.pose("toy")[2] + tall / 2 - 0.005
    others = np.array([cell.pose(o["id"])[:2] for o in WORLD["objects"] if o["id"] != "toy"])
    assert not inside(others, f.center[:2], f.yaw, f.size[:2], 0.0).any()
