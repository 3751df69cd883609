"""``twin capture``: spawn a scene, solve its goal and write the goal and current images.

Everything is written into a staging folder first and moved into place file by file with
atomic renames, so an error leaves the output folder as it was.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image

from perception import Scene
from perception.files import staged_folder

from .camera import CameraRenderer
from .errors import JointStateError, TwinError
from .goal import goal_pose
from .kinematics import ArmKinematics
from .robot import ARM_JOINTS, CAMERA_NAME
from .telemetry import NullTelemetry
from .world import World

OUTPUTS = ("scene.json", "twin.xml", "goal.png", "current.png", "meta.json")


class CaptureResult(NamedTuple):
    """Paths written and the solved goal."""

    out_dir: Path
    goal_q: np.ndarray
    goal_camera_pose: np.ndarray


def load_joint_state(path: Path) -> dict[str, float]:
    """Read ``{"name": angle_rad, ...}`` (or ``{"position": {...}}``) from JSON.

    Raises:
        JointStateError: unreadable file, wrong shape or a non-number.
    """
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise JointStateError(f"{path}: cannot read a joint state: {err}") from None
    if isinstance(data, dict) and isinstance(data.get("position"), dict):
        data = data["position"]
    if not isinstance(data, dict):
        raise JointStateError(f"{path}: expected an object of joint name -> angle [rad]")
    for name, value in data.items():
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise JointStateError(f"{path}: {name} = {value!r} is not a number")
    return {k: float(v) for k, v in data.items()}


def _meta(world: World, cam: CameraRenderer, goal_q: np.ndarray, goal_T: np.ndarray) -> dict:
    k = cam.intrinsics
    return {
        "camera": {
            "name": CAMERA_NAME,
            "width": k.width,
            "height": k.height,
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "convention": "pose axes are MuJoCo's: the camera looks along -z, image up is +y",
        },
        "goal": {
            "camera_pose": goal_T.tolist(),
            "joint_names": list(ARM_JOINTS),
            "joint_angles": goal_q.tolist(),
            "target": world.scene.target.id,
        },
        "current": {
            "camera_pose": world.camera_pose().tolist(),
            "joint_names": list(world.joint_names),
            "joint_angles": world.data.qpos.tolist(),
        },
        "frame": "WAIST (x forward, y left, z up); metres and radians",
    }


def _write_png(path: Path, rgb: np.ndarray) -> None:
    Image.fromarray(rgb).save(path, format="PNG")


def capture(
    scene: Scene,
    out_dir: Path,
    width: int,
    height: int,
    joint_state: dict[str, float] | None = None,
    telemetry: NullTelemetry | None = None,
    origin: str = "scene",
) -> CaptureResult:
    """Build the twin of ``scene``, render goal and current wrist views into ``out_dir``.

    Raises:
        perception.SceneError, twin.errors.TwinError: bad input, named after ``origin``;
            nothing was written.
    """
    try:
        world = World(scene)
        if joint_state:
            world.set_joint_state(joint_state)
        contacts = world.robot_contacts()
        if contacts:
            robot, other, depth = contacts[0]
            raise JointStateError(
                f"the robot's current pose touches {other} with {robot} "
                f"({depth * 1000:.1f} mm deep)"
            )
        kin = ArmKinematics(locked=world.data.qpos.copy())
        goal = goal_pose(world, kin)
    except TwinError as err:
        raise type(err)(f"{origin}: {err}") from None
    current_q = world.arm_q
    with (
        CameraRenderer(world.model, CAMERA_NAME, width, height) as cam,
        staged_folder(out_dir) as stage,
    ):
        current = cam.rgb(world.data)
        _write_png(stage / "current.png", current)
        meta = _meta(world, cam, goal.q, goal.camera_pose)
        world.set_arm(goal.q)
        goal_image = cam.rgb(world.data)
        _write_png(stage / "goal.png", goal_image)
        world.set_arm(current_q)
        (stage / "scene.json").write_text(scene.to_json())
        (stage / "twin.xml").write_text(world.spec.to_xml())
        (stage / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        tel = telemetry or NullTelemetry()
        tel.scene(world)  # the robot as it is now, beside the goal view
        tel.wrist_pinhole(cam.intrinsics)
        tel.goal(goal_image)
        tel.current(current)
    return CaptureResult(out_dir, goal.q, goal.camera_pose)
