"""The cell's RGB-D camera inside the twin: renders from its calibrated pose, and the robot mask.

MuJoCo's camera takes a real camera's pinhole exactly: ``focal_pixel`` and a principal point
given as its offset from the image centre (the sign flipped: measured here to 0.1 px against
a projected point), so a render lines up with the real frame pixel for pixel.

:func:`robot_mask` is the twin's half of the self-filter (as ROS's ``robot_self_filter``
does it): HIRO is rendered alone, at its measured joint state, from the calibrated camera,
and every pixel whose measured depth lies within a margin of the rendered robot is masked, so
perception (which takes the mask and stays a leaf) never sees the robot's own points.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import mujoco
import numpy as np

from perception import CameraInfo
from perception.geometry import quaternion

from .camera import MJ_TO_CV, SharedRenderer
from .errors import JointStateError
from .robot import HOME_KEY, ROBOT_XML, joint_table

CELL_CAMERA = "cell_camera"


def add_cell_camera(spec: mujoco.MjSpec, camera: CameraInfo, world_T_camera: np.ndarray) -> None:
    """Add the cell camera (OpenCV pose in WAIST) to ``spec``, its offscreen buffer sized."""
    w, h = camera.width, camera.height
    g = spec.visual.global_
    g.offwidth, g.offheight = max(g.offwidth, w), max(g.offheight, h)
    quat = quaternion(world_T_camera[:3, :3] @ MJ_TO_CV)
    cam = spec.worldbody.add_camera(name=CELL_CAMERA, pos=world_T_camera[:3, 3].tolist(), quat=quat)
    cam.resolution = [w, h]
    cam.sensor_size = [w * 1e-3, h * 1e-3]  # only the ratio to the focal length matters
    cam.focal_pixel = [camera.fx, camera.fy]
    cam.principal_pixel = [(w - 1) / 2 - camera.cx, (h - 1) / 2 - camera.cy]


def render(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    width: int,
    height: int,
    camera: str = CELL_CAMERA,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour (H, W, 3) uint8 and depth along the optical axis (H, W) [m] of a fixed camera."""
    with SharedRenderer(model, height, width) as r:
        r.update_scene(data, camera=camera)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(data, camera=camera)
        depth = r.render().copy()
    return rgb, depth


def robot_depth(
    camera: CameraInfo, world_T_camera: np.ndarray, joint_state: dict[str, float] | None
) -> np.ndarray:
    """Depth [m] of HIRO alone at ``joint_state`` (home where unset); inf where it is not.

    Raises:
        JointStateError: an unknown joint or a value outside its limits.
    """
    pinhole = (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
    model, data, renderer = _robot_view(pinhole, tuple(np.asarray(world_T_camera).ravel()))
    mujoco.mj_resetDataKeyframe(model, data, model.key(HOME_KEY).id)
    table = joint_table()
    for name, value in (joint_state or {}).items():
        if name not in table.names:
            raise JointStateError(f"unknown joint {name!r}; known: {', '.join(table.names)}")
        data.qpos[table.names.index(name)] = value
    mujoco.mj_forward(model, data)
    renderer.update_scene(data, camera=CELL_CAMERA)
    depth = renderer.render()
    far = model.vis.map.zfar * model.stat.extent
    return np.where(depth < 0.99 * far, depth, np.inf).astype(np.float32)


@lru_cache(maxsize=4)
def _robot_view(
    pinhole: tuple, pose: tuple[float, ...]
) -> tuple[mujoco.MjModel, mujoco.MjData, mujoco.Renderer]:
    """HIRO alone with the cell camera, and a depth renderer, built once per camera and pose.

    A live capture asks for the same calibrated camera every frame; compiling the model and
    opening a GL context per frame would cost more than rendering it.
    """
    w, h, fx, fy, cx, cy = pinhole
    camera = CameraInfo(width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy)
    spec = mujoco.MjSpec.from_file(str(ROBOT_XML))
    add_cell_camera(spec, camera, np.reshape(pose, (4, 4)))
    model = spec.compile()
    renderer = mujoco.Renderer(model, h, w)
    renderer.enable_depth_rendering()
    return model, mujoco.MjData(model), renderer


def robot_mask(
    measured: np.ndarray,
    camera: CameraInfo,
    world_T_camera: np.ndarray,
    joint_state: dict[str, float] | None,
    margin: float = 0.03,
    grow_px: int = 7,
) -> np.ndarray:
    """(H, W) pixels of ``measured`` depth [m] that are the robot's own.

    A pixel is the robot's when its depth lies between the nearest and the farthest robot
    surface rendered within ``grow_px`` of it, widened by ``margin`` [m]: that absorbs the
    calibration's and the model's errors at the robot's outline without masking the table
    seen past it. The robot is rendered at half the resolution (a quarter of the pixels to
    read back; the outline is ``grow_px`` wide anyway) and the bounds scaled back up.
    """
    h, w = measured.shape
    half = CameraInfo(
        width=(w + 1) // 2,
        height=(h + 1) // 2,
        fx=camera.fx / 2,
        fy=camera.fy / 2,
        cx=(camera.cx + 0.5) / 2 - 0.5,
        cy=(camera.cy + 0.5) / 2 - 0.5,
    )
    rendered = robot_depth(half, world_T_camera, joint_state)
    square = np.ones((2 * ((grow_px + 1) // 2) + 1,) * 2, np.uint8)
    near = cv2.erode(rendered, square, borderType=cv2.BORDER_REFLECT)
    far = cv2.dilate(
        np.where(np.isfinite(rendered), rendered, -np.inf).astype(np.float32),
        square,
        borderType=cv2.BORDER_REFLECT,
    )
    near, far = (cv2.resize(b, (w, h), interpolation=cv2.INTER_NEAREST) for b in (near, far))
    with np.errstate(invalid="ignore"):
        return (measured >= near - margin) & (measured <= far + margin)
