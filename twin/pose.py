"""The hand-pose difference Δx of paper §4.1: the label of CNN_approach and the oracle's v_g.

Frame and units: Δx is expressed in the camera frame at Image 1 (MuJoCo camera axes: the camera
looks along -z, image up is +y); its first three entries are the translation of the optical
centre [m], its last three a rotation vector [rad]. Moving the camera by the translation in its
own axes and then rotating it by the rotation vector reaches the pose of Image 2 exactly.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from perception.geometry import from_rotvec, rotvec


def pose_difference(pose_1: np.ndarray, pose_2: np.ndarray) -> np.ndarray:
    """(6,) motion from camera pose 1 to camera pose 2: pose_2 = pose_1 @ [exp(r), t]."""
    rel = np.linalg.inv(pose_1) @ pose_2
    return np.concatenate([rel[:3, 3], rotvec(rel[:3, :3])])


def apply_difference(pose_1: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The 4x4 pose reached from ``pose_1`` by the motion ``delta`` (the inverse of the above)."""
    step = np.eye(4)
    step[:3, :3] = from_rotvec(np.asarray(delta[3:], dtype=float))
    step[:3, 3] = delta[:3]
    return pose_1 @ step


def invert_difference(delta: np.ndarray) -> np.ndarray:
    """(N, 6) motions back: from pose 2, (-R^T t, -r) reaches pose 1 (vectorised)."""
    delta = np.asarray(delta, dtype=float).reshape(-1, 6)
    back = Rotation.from_rotvec(delta[:, 3:]).inv()
    return np.hstack([-back.apply(delta[:, :3]), -delta[:, 3:]])
