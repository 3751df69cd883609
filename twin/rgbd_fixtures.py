"""Our own RGBD fixtures: the twin seen by a virtual tabletop RGBD camera, made realistic.

A colour + depth camera (640x480, fovy 42.5 deg, about a RealSense D435's) looks at the table
from the far side, obliquely. The true depth passes through a sensor model: noise growing with
the square of the distance, 1 mm quantisation, holes at depth discontinuities (flying pixels
removed), on grazing surfaces and on dark ones, and an invalid border. Each folder gets
``truth.json`` with the true objects, table and camera, so perception can be scored.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from perception import Scene, scene_from_dict
from perception.files import staged_folder
from perception.geometry import quaternion, yaw_quaternion
from perception.scene import NOMINAL_TABLE

from .camera import MJ_TO_CV
from .cell_camera import render
from .robot import ARM_JOINTS, joint_table
from .world import build_spec

WIDTH, HEIGHT, FOVY = 640, 480, 42.5
TABLE = NOMINAL_TABLE.model_dump()
CAMERA_POSITION = np.array([0.95, 0.12, 0.30])  # [m], WAIST frame: across the table
CAMERA_LOOK_AT = np.array([0.38, 0.12, -0.12])


class DepthModel(NamedTuple):
    """Parameters of the synthetic depth sensor."""

    sigma0: float = 0.0005  # noise at zero range [m]
    sigma2: float = 0.0010  # noise growth per m^2 of range [m]
    edge_jump: float = 0.015  # discontinuity that becomes a hole [m]
    grazing_deg: float = 78.0  # surfaces seen more obliquely give no reading
    dark: int = 30  # luminance below which half the pixels give no reading
    border: int = 6  # invalid border [px]
    max_range: float = 2.0  # [m]


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 pose of a MuJoCo-convention camera at ``position`` looking at ``target``."""
    back = position - target
    z = back / np.linalg.norm(back)
    x = np.cross((0.0, 0.0, 1.0), z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = position
    return T


def render_view(
    scene: Scene, world_T_cam: np.ndarray, arm_q: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Colour and true depth of the fixture camera at ``world_T_cam`` (MuJoCo axes).

    The robot stands at home, its left arm at ``arm_q`` when given.
    """
    spec = build_spec(scene)
    quat = quaternion(world_T_cam[:3, :3])
    spec.worldbody.add_camera(name="rgbd", pos=world_T_cam[:3, 3].tolist(), quat=quat, fovy=FOVY)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    if arm_q is not None:
        data.qpos[joint_table().index(ARM_JOINTS)] = arm_q
    mujoco.mj_forward(model, data)
    return render(model, data, WIDTH, HEIGHT, camera="rgbd")


def intrinsics() -> dict[str, float]:
    """fx, fy, cx, cy of the fixture camera [px]."""
    f = (HEIGHT / 2) / math.tan(math.radians(FOVY) / 2)
    return {"fx": f, "fy": f, "cx": (WIDTH - 1) / 2, "cy": (HEIGHT - 1) / 2}


def sensor_depth(
    depth: np.ndarray, rgb: np.ndarray, rng: np.random.Generator, m: DepthModel | None = None
) -> np.ndarray:
    """The true planar depth [m] as a sensor reports it: uint16 millimetres, 0 = no reading."""
    m = m or DepthModel()
    k = intrinsics()
    z = depth.astype(np.float64)
    z[z > m.max_range] = 0.0
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    pts = np.stack([(u - k["cx"]) * z / k["fx"], (v - k["cy"]) * z / k["fy"], z], axis=-1)
    du = np.gradient(pts, axis=1)
    dv = np.gradient(pts, axis=0)
    normal = np.cross(du, dv)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True) + 1e-12
    ray = pts / (np.linalg.norm(pts, axis=-1, keepdims=True) + 1e-12)
    cos = np.abs(np.sum(normal * ray, axis=-1))
    jump = np.zeros_like(z, dtype=bool)
    for axis in (0, 1):
        d = np.abs(np.diff(z, axis=axis)) > m.edge_jump
        if axis == 0:
            jump[1:] |= d
            jump[:-1] |= d
        else:
            jump[:, 1:] |= d
            jump[:, :-1] |= d
    luminance = rgb.astype(float) @ (0.299, 0.587, 0.114)
    holes = jump | (cos < math.cos(math.radians(m.grazing_deg)))
    holes |= (luminance < m.dark) & (rng.random(z.shape) < 0.5)
    noisy = z + rng.normal(0.0, 1.0, z.shape) * (m.sigma0 + m.sigma2 * z * z)
    out = np.round(noisy * 1000.0)
    out[holes | (z <= 0)] = 0
    b = m.border
    out[:b], out[-b:], out[:, :b], out[:, -b:] = 0, 0, 0, 0
    return np.clip(out, 0, 65535).astype(np.uint16)


class FixtureSpec(NamedTuple):
    """One fixture folder."""

    name: str
    objects: list[dict]
    with_pose: bool = True  # write T_world_camera into camera.json
    bump_after: int | None = None  # sequence: frames from this index are moved
    frames: int = 1


def _obj(
    oid: str,
    role: str,
    kind: str,
    xy: tuple[float, float],
    yaw_deg: float = 0.0,
    size: tuple[float, float, float] | None = None,
    radius: float | None = None,
    height: float | None = None,
) -> dict:
    h = size[2] if size is not None else height
    d = {
        "id": oid,
        "kind": kind,
        "role": role,
        "position": [xy[0], xy[1], TABLE["height"] + h / 2],
        "quaternion": yaw_quaternion(math.radians(yaw_deg)),
    }
    if kind == "box":
        d["size"] = list(size)
    else:
        d["radius"], d["height"] = radius, height
    return d


FIXTURES = [
    FixtureSpec(
        "single_box", [_obj("target", "target", "box", (0.36, 0.15), 20, size=(0.05, 0.10, 0.04))]
    ),
    FixtureSpec(
        "single_cylinder",
        [_obj("target", "target", "cylinder", (0.38, 0.06), radius=0.03, height=0.08)],
        with_pose=False,
    ),
    FixtureSpec(
        "target_obstacles",
        [
            _obj("target", "target", "box", (0.34, 0.12), -10, size=(0.04, 0.08, 0.03)),
            _obj("obstacle_0", "obstacle", "box", (0.46, 0.27), 30, size=(0.06, 0.06, 0.10)),
            _obj("obstacle_1", "obstacle", "cylinder", (0.44, -0.04), radius=0.025, height=0.12),
        ],
    ),
    FixtureSpec(
        "touching",
        [  # side by side across the view, the cylinder against the box's long side
            _obj("target", "target", "box", (0.38, 0.08), 0, size=(0.06, 0.12, 0.05)),
            _obj("obstacle_0", "obstacle", "cylinder", (0.38, 0.17), radius=0.03, height=0.07),
        ],
    ),
    FixtureSpec(
        "bump_sequence",
        [
            _obj("target", "target", "box", (0.35, 0.08), 35, size=(0.045, 0.09, 0.035)),
            _obj("obstacle_0", "obstacle", "cylinder", (0.46, 0.20), radius=0.03, height=0.09),
        ],
        bump_after=2,
        frames=4,
    ),
]
#: The camera bump of the sequence fixture: 10 mm along x, 1 deg about the camera's y axis.
BUMP_TRANSLATION = np.array([0.010, 0.0, 0.0])
BUMP_ROTATION_DEG = 1.0


def _write_png(path: Path, array: np.ndarray) -> None:
    Image.fromarray(array).save(path, format="PNG", optimize=True)


def make_fixture(spec: FixtureSpec, out: Path, seed: int) -> None:
    """Render one fixture folder into ``out`` (replaced atomically)."""
    rng = np.random.default_rng(seed)
    scene = scene_from_dict(
        {"table": TABLE, "objects": spec.objects, "source": f"twin fixture {spec.name}"}
    )
    base = look_at(CAMERA_POSITION, CAMERA_LOOK_AT)
    bumped = base.copy()
    bump_R = Rotation.from_rotvec(np.radians(BUMP_ROTATION_DEG) * base[:3, 1]).as_matrix()
    bumped[:3, :3] = bump_R @ base[:3, :3]
    bumped[:3, 3] = base[:3, 3] + base[:3, :3] @ BUMP_TRANSLATION
    with staged_folder(out, whole=True) as stage:
        for i in range(spec.frames):
            pose = bumped if spec.bump_after is not None and i >= spec.bump_after else base
            rgb, depth = render_view(scene, pose)
            suffix = "" if spec.frames == 1 else f"_{i:03d}"
            _write_png(stage / f"color{suffix}.png", rgb)
            _write_png(stage / f"depth{suffix}.png", sensor_depth(depth, rgb, rng))
        cv = base.copy()
        cv[:3, :3] = base[:3, :3] @ MJ_TO_CV
        camera = {"width": WIDTH, "height": HEIGHT, **intrinsics(), "depth_scale": 1000.0}
        if spec.with_pose:
            camera["T_world_camera"] = cv.tolist()
        (stage / "camera.json").write_text(json.dumps(camera, indent=2) + "\n")
        truth = {
            "scene": json.loads(scene.to_json()),
            "T_world_camera": cv.tolist(),
            "table_normal": [0.0, 0.0, 1.0],
        }
        if spec.bump_after is not None:
            truth["bump"] = {
                "from_frame": spec.bump_after,
                "translation_m": float(np.linalg.norm(BUMP_TRANSLATION)),
                "rotation_deg": BUMP_ROTATION_DEG,
            }
        (stage / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")


def make_fixtures(root: Path) -> list[Path]:
    """All fixture folders under ``root``."""
    out = []
    for i, spec in enumerate(FIXTURES):
        make_fixture(spec, root / spec.name, seed=i)
        out.append(root / spec.name)
    return out
