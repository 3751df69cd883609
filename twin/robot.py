"""The HIRO model files and the joint facts read from them.

``models/hiro/robot.xml`` is the single source of truth for the kinematics: MuJoCo compiles
it and Pinocchio parses the same file (see :mod:`twin.kinematics`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

MODEL_DIR = Path(__file__).parent / "models" / "hiro"
ROBOT_XML = MODEL_DIR / "robot.xml"
SCENE_XML = MODEL_DIR / "scene.xml"

#: The joints the servo loop moves (the paper uses the left arm only).
ARM_JOINTS: tuple[str, ...] = tuple(f"LARM_JOINT{i}" for i in range(6))
#: HIRO's left-hand finger joints: proximal and distal of one finger, then of the other.
FINGER_JOINTS: tuple[str, ...] = tuple(f"LHAND_JOINT{i}" for i in range(4))
#: Names of the wrist camera and of the site Pinocchio sees in its place.
CAMERA_NAME = "wrist_cam"
HOME_KEY = "home"


@dataclass(frozen=True)
class JointTable:
    """Every joint of the model in qpos order, with its limits.

    Attributes:
        names: joint names in qpos order.
        lower: lower position limits [rad].
        upper: upper position limits [rad].
        velocity: velocity limits [rad/s].
        home: the ``home`` keyframe [rad].
    """

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    home: np.ndarray

    def index(self, names: tuple[str, ...]) -> np.ndarray:
        """Qpos indices of ``names``."""
        return np.array([self.names.index(n) for n in names])


@cache
def joint_table() -> JointTable:
    """Read the joint table from robot.xml (cached: the file does not change at run time)."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    names = tuple(model.joint(i).name for i in range(model.njnt))
    velocity = np.array(model.numeric("velocity_limit").data, dtype=float)
    if velocity.shape != (model.nq,):
        raise ValueError(f"{ROBOT_XML}: velocity_limit has {velocity.size} values, nq={model.nq}")
    arrays = [
        model.jnt_range[:, 0].copy(),
        model.jnt_range[:, 1].copy(),
        velocity,
        model.key(HOME_KEY).qpos.copy(),
    ]
    for a in arrays:
        a.setflags(write=False)
    return JointTable(names, *arrays)
