"""The MuJoCo world built from a scene: HIRO, the table, the target and the obstacles.

Objects and table are static bodies (the twin mirrors the real scene; nothing is pushed).
A target the hand holds is a part of the hand: fixed to the wrist where the grasp left it, so
a transfer's collision checks see what it carries, and its pinch is the robot's own.
The target is white with a red cross on its top face and obstacles are grey (paper Fig. 5):
the networks learn from exactly these colours.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Iterator

import mujoco
import numpy as np

from perception import Scene, SceneObject
from perception.geometry import yaw_matrix, yaw_quaternion

from .errors import JointStateError, SceneRejected
from .robot import ARM_JOINTS, CAMERA_NAME, FINGER_JOINTS, SCENE_XML, joint_table

TARGET_RGBA = (0.95, 0.95, 0.95, 1.0)
CROSS_RGBA = (0.85, 0.05, 0.05, 1.0)
OBSTACLE_RGBA = (0.5, 0.5, 0.5, 1.0)
TABLE_RGBA = (0.55, 0.45, 0.35, 1.0)
TABLE_THICKNESS = 0.03  # [m]
CROSS_THICKNESS = 0.0005  # [m]: raised above the top face so it never z-fights
#: Allowed overlap before two solids count as interpenetrating [m].
PENETRATION_TOLERANCE = 0.001
#: An object's bottom may sit this far below or above the table top [m].
RESTING_TOLERANCE = 0.002


def _add_cross(body: mujoco.MjsBody, obj: SceneObject, top: float) -> None:
    """Two thin red bars on the object's top face, 80 % of its extents long."""
    ex, ey, _ = obj.extents
    width = 0.2 * min(ex, ey)
    for name, (lx, ly) in (("x", (0.8 * ex, width)), ("y", (width, 0.8 * ey))):
        body.add_geom(
            name=f"{obj.id}/cross_{name}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[lx / 2, ly / 2, CROSS_THICKNESS / 2],
            pos=[0.0, 0.0, top + CROSS_THICKNESS / 2],
            rgba=list(CROSS_RGBA),
            contype=0,
            conaffinity=0,
        )


#: The body a held object is fixed to: the wrist, which carries the camera and the fingers.
WRIST_BODY = "LARM_JOINT5_Link"


def _add_object(spec: mujoco.MjSpec, obj: SceneObject, held: np.ndarray | None = None) -> None:
    if held is None:
        parent, pos, quat = spec.worldbody, list(obj.position), list(obj.quaternion)
    else:
        parent, pose = spec.body(WRIST_BODY), _wrist_T_camera(spec) @ held
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, pose[:3, :3].flatten())
        pos, quat = pose[:3, 3].tolist(), quat.tolist()
    body = parent.add_body(name=obj.id, pos=pos, quat=quat)
    rgba = TARGET_RGBA if obj.role == "target" else OBSTACLE_RGBA
    if obj.kind == "box":
        assert obj.size is not None
        gtype, size = mujoco.mjtGeom.mjGEOM_BOX, [s / 2 for s in obj.size]
    else:
        assert obj.radius is not None and obj.height is not None
        gtype, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [obj.radius, obj.height / 2, 0.0]
    body.add_geom(name=obj.id, type=gtype, size=size, rgba=list(rgba))
    if obj.role == "target":
        _add_cross(body, obj, obj.extents[2] / 2)


def _wrist_T_camera(spec: mujoco.MjSpec) -> np.ndarray:
    """The wrist camera site's pose in WRIST_BODY's frame, 4x4."""
    site = spec.site(CAMERA_NAME)
    T = np.eye(4)
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(site.quat, dtype=float))
    T[:3, :3], T[:3, 3] = mat.reshape(3, 3), site.pos
    return T


def build_spec(scene: Scene, held: np.ndarray | None = None) -> mujoco.MjSpec:
    """The MjSpec of the robot scene plus the table and every object.

    With ``held`` (the target's 4x4 pose in the wrist camera's frame) the target is fixed
    to the wrist there, not stood on the table.
    """
    spec = mujoco.MjSpec.from_file(str(SCENE_XML))
    t = scene.table
    table = spec.worldbody.add_body(
        name="table",
        pos=[t.center[0], t.center[1], t.height - TABLE_THICKNESS / 2],
        quat=yaw_quaternion(t.yaw),
    )
    table.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[t.size[0] / 2, t.size[1] / 2, TABLE_THICKNESS / 2],
        rgba=list(TABLE_RGBA),
    )
    for obj in scene.objects:
        _add_object(spec, obj, held if obj.role == "target" else None)
    return spec


def _check_resting(scene: Scene, held: bool) -> None:
    """Every object stands on the table top, inside its rectangle (a held target aside)."""
    t = scene.table
    R = yaw_matrix(t.yaw)[:2, :2]
    for i, obj in enumerate(scene.objects):
        if held and obj.role == "target":
            continue
        field = f"objects[{i}] ({obj.id})"
        bottom = obj.position[2] - obj.extents[2] / 2
        gap = bottom - t.height
        if gap < -RESTING_TOLERANCE:
            raise SceneRejected(
                f"{field}.position[2] = {obj.position[2]:.4f}: the object reaches "
                f"{-gap * 1000:.1f} mm below the table top at z = {t.height:.4f}"
            )
        if gap > RESTING_TOLERANCE:
            raise SceneRejected(
                f"{field}.position[2] = {obj.position[2]:.4f}: the object floats "
                f"{gap * 1000:.1f} mm above the table top at z = {t.height:.4f}"
            )
        u, v = (np.asarray(obj.position[:2]) - t.center) @ R
        if abs(u) > t.size[0] / 2 or abs(v) > t.size[1] / 2:
            raise SceneRejected(
                f"{field}.position = {list(obj.position)}: not over the table "
                f"(centre {list(t.center)}, size {list(t.size)})"
            )


def robot_mask(model: mujoco.MjModel) -> np.ndarray:
    """Per geom: whether it belongs to the robot (a body whose root is WAIST)."""
    return model.body_rootid[model.geom_bodyid] == model.body("WAIST").id


def robot_touches(
    data: mujoco.MjData,
    is_robot: np.ndarray,
    min_depth: float = -math.inf,
    spared: tuple[np.ndarray, int] | None = None,
) -> list[tuple[int, int, float]]:
    """(robot geom, other geom, depth [m]) of each contact between the robot and the rest.

    Only those at least ``min_depth`` deep; ``spared`` (a mask of robot geoms, and one other
    geom) leaves out the contacts between them: a grasp's fingers on its target. Read from
    MuJoCo's contact arrays at once: the servo asks every step, and neither a clear step nor
    a pinch held step after step costs per-contact Python.
    """
    n = data.ncon
    if n == 0:
        return []
    geom = data.contact.geom[:n]
    mine = is_robot[geom]
    keep = (mine[:, 0] != mine[:, 1]) & (-data.contact.dist[:n] >= min_depth)
    if spared is not None:
        mask, other = spared
        keep &= ~(mask[geom].any(axis=1) & (geom == other).any(axis=1))
    out = []
    for k in np.flatnonzero(keep):
        robot, other = geom[k] if mine[k, 0] else geom[k, ::-1]
        out.append((int(robot), int(other), -float(data.contact.dist[k])))
    return out


class World:
    """A compiled twin: model, data and the indices the servo loop and capture need.

    Args:
        scene: a validated scene; rejected with :class:`SceneRejected` when impossible.
        held: the target's 4x4 pose in the wrist camera's frame when the hand holds it (its
            scene pose is then where it was picked from); None: it stands on the table.
    """

    def __init__(self, scene: Scene, held: np.ndarray | None = None) -> None:
        _check_resting(scene, held is not None)
        self.scene = scene
        self.held = held
        self.spec = build_spec(scene, held)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        table = joint_table()
        self.joint_names = table.names
        self.arm_qpos = table.index(ARM_JOINTS)
        self.finger_qpos = table.index(FINGER_JOINTS)
        self.camera_id = self.model.camera(CAMERA_NAME).id
        self.object_geoms = {o.id: self.model.geom(o.id).id for o in scene.objects}
        self.table_geom = self.model.geom("table").id
        self._is_robot = robot_mask(self.model)
        self.robot_geoms = frozenset(np.flatnonzero(self._is_robot).tolist())
        self.reset()
        self._check_interpenetration()

    def reset(self) -> None:
        """Put the robot at the ``home`` keyframe."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        mujoco.mj_forward(self.model, self.data)

    def _check_interpenetration(self) -> None:
        objs = [o for o in self.scene.objects if self.held is None or o.role != "target"]
        for (i, a), (j, b) in itertools.combinations(enumerate(objs), 2):
            dist = mujoco.mj_geomDistance(
                self.model, self.data, self.object_geoms[a.id], self.object_geoms[b.id], 0.01, None
            )
            if dist < -PENETRATION_TOLERANCE:
                raise SceneRejected(
                    f"objects[{i}] ({a.id}) and objects[{j}] ({b.id}) interpenetrate by "
                    f"{-dist * 1000:.1f} mm"
                )

    @property
    def arm_q(self) -> np.ndarray:
        """Left-arm joint angles [rad]."""
        return self.data.qpos[self.arm_qpos].copy()

    def set_arm(self, q: np.ndarray) -> None:
        """Place the left arm kinematically (the twin follows measured joint states)."""
        self.data.qpos[self.arm_qpos] = q
        mujoco.mj_forward(self.model, self.data)

    @contextlib.contextmanager
    def padded(self, margin: float) -> Iterator[None]:
        """Within the block, the robot touches an object when it comes within ``margin`` [m].

        A path planned to miss an object by nothing is not followed by the arm to the
        millimetre; planned in the padded twin, it keeps ``margin`` clear of every object.
        """
        geoms = list(self.object_geoms.values())
        saved = self.model.geom_margin[geoms].copy()
        self.model.geom_margin[geoms] = saved + margin
        try:
            mujoco.mj_forward(self.model, self.data)
            yield
        finally:
            self.model.geom_margin[geoms] = saved
            mujoco.mj_forward(self.model, self.data)

    def gaps(self, oid: str) -> dict[str, float]:
        """Distance [m] from object ``oid`` to each other object (at most 1 m; < 0: overlap)."""
        g = self.object_geoms[oid]
        return {
            other: mujoco.mj_geomDistance(self.model, self.data, g, h, 1.0, None)
            for other, h in self.object_geoms.items()
            if other != oid
        }

    @contextlib.contextmanager
    def untouchable(self, oid: str) -> Iterator[None]:
        """Within the block, object ``oid`` touches nothing (a stale belief the hand leaves)."""
        g = self.object_geoms[oid]
        saved = self.model.geom_contype[g], self.model.geom_conaffinity[g]
        self.model.geom_contype[g] = self.model.geom_conaffinity[g] = 0
        try:
            mujoco.mj_forward(self.model, self.data)
            yield
        finally:
            self.model.geom_contype[g], self.model.geom_conaffinity[g] = saved
            mujoco.mj_forward(self.model, self.data)

    @property
    def fingers(self) -> np.ndarray:
        """Finger joint angles [rad], FINGER_JOINTS order."""
        return self.data.qpos[self.finger_qpos].copy()

    def set_fingers(self, angles: np.ndarray) -> None:
        """Place the fingers kinematically [rad] (the hand's measured or planned state)."""
        self.data.qpos[self.finger_qpos] = angles
        mujoco.mj_forward(self.model, self.data)

    def set_joint_state(self, state: dict[str, float]) -> None:
        """Set named joints [rad]; unknown names and values outside the limits are refused."""
        table = joint_table()
        for name, value in state.items():
            if name not in table.names:
                raise JointStateError(f"unknown joint {name!r}; known: {', '.join(table.names)}")
            i = table.names.index(name)
            if not (table.lower[i] <= value <= table.upper[i]) or not math.isfinite(value):
                raise JointStateError(
                    f"{name} = {value}: outside its limits [{table.lower[i]}, {table.upper[i]}]"
                )
            self.data.qpos[i] = value
        mujoco.mj_forward(self.model, self.data)

    def camera_pose(self) -> np.ndarray:
        """World pose of the wrist camera, MuJoCo convention (looks along -z, y up), 4x4."""
        T = np.eye(4)
        T[:3, :3] = self.data.cam_xmat[self.camera_id].reshape(3, 3)
        T[:3, 3] = self.data.cam_xpos[self.camera_id]
        return T

    def robot_contacts(self) -> list[tuple[str, str, float]]:
        """Contacts between the robot and the table or an object: (robot geom, other, depth [m])."""
        geom = self.model.geom
        touches = robot_touches(self.data, self._is_robot)
        return [(geom(r).name, geom(o).name, depth) for r, o, depth in touches]
