"""The cell's world: HIRO, a table and objects with mass and friction, in a MuJoCo model of its own.

This is the truth the stack is judged against, never a copy of the twin: it is built here from
HIRO's description file and a world file (a printed ChArUco board on the table drawn as the
twin draws one), objects are free bodies that fall, slide and are pushed, the fingers are driven
by force-limited position servos and stop where an object stops them, and the arm follows its
joint trajectory exactly (HIRO's servos are far stiffer than anything on the table can push
back). Nothing outside :mod:`cell` reads it.

A world file (JSON) lists the table and the objects::

    {"table": {"height": -0.12, "center": [0.4, 0.1], "size": [0.5, 0.8]},
     "objects": [{"id": "box", "shape": "box", "size": [0.04, 0.08, 0.05],
                  "position": [0.40, 0.10], "yaw_deg": 20, "mass": 0.1, "friction": 1.0}]}

Shapes: ``box`` (size), ``cylinder`` (radius, height) and four that are neither (radius,
height): ``mug`` (an open cylinder of wall segments on a base, with a handle), ``bottle`` (a
body, a shoulder and a neck), ``bowl`` (a flared open wall on a narrow base, ``radius`` its
rim) and ``can`` (a tapered can, narrowing to TAPER of its base radius at the top), each
standing on the table (or, with ``"on": ID``, on that object). ``camera`` places the cell's
RGB-D camera and ``look`` sets the light and the table's colour.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Literal

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from drivers.hand import HAND_JOINTS
from perception.charuco import BoardSpec, board_on_table
from twin.calibration import BOARD_THICKNESS, add_board

#: HIRO's description: the robot, not the twin's scene (the same file a real cell's URDF is).
ROBOT_XML = Path(__file__).resolve().parents[1] / "twin" / "models" / "hiro" / "robot.xml"
ARM_JOINTS = tuple(f"LARM_JOINT{i}" for i in range(6))
#: Physics step [s]: 1 kHz keeps finger contacts stiff and stable.
TIMESTEP = 0.001
#: Finger joint torque at 100 % effort [N m] (about 20 N at the pads; HIRO publishes none).
FINGER_TORQUE = 1.0
#: Pads as HIRO's are: flat, 26 mm long, 14 mm wide [m].
PAD_LENGTH, PAD_THICKNESS, PAD_WIDTH = 0.026, 0.007, 0.014
#: Inertia added to every joint that follows a trajectory [kg m^2]: no contact moves it.
FOLLOWER_ARMATURE = 1e4
MUG_WALL, MUG_SEGMENTS = 0.004, 16  # [m], segments of a mug's or a bowl's wall
TAPER = 0.75  # a tapered can's top radius, of its base radius
BOWL_BASE = 0.55  # a bowl's base radius, of its rim radius
CAMERA = "rgbd"  # the cell's RGB-D camera, when a model is built with it
TOUCH = 0.0  # any penetration of a free object is a touch: pushed, it barely sinks in [m]

Length = Annotated[float, Field(gt=0.0, le=1.0)]


class TableSpec(BaseModel):
    """The table top."""

    model_config = ConfigDict(extra="forbid")
    height: float = -0.12
    center: tuple[float, float] = (0.40, 0.10)
    size: tuple[Length, Length] = (0.5, 0.8)


class ObjectSpec(BaseModel):
    """One object on the table (or on another object)."""

    model_config = ConfigDict(extra="forbid")
    id: str = Field(min_length=1)
    shape: Literal["box", "cylinder", "mug", "bottle", "bowl", "can", "toy"]
    size: tuple[Length, Length, Length] | None = None
    radius: Length | None = None
    height: Length | None = None
    position: tuple[float, float]
    yaw_deg: float = 0.0
    mass: float = Field(0.15, gt=0.0, le=5.0)
    friction: float = Field(1.0, gt=0.0, le=3.0)
    rgba: tuple[float, float, float, float] = (0.55, 0.55, 0.6, 1.0)
    on: str | None = Field(None, description="the id of the object it stands on")

    def tall(self) -> float:
        """Its height [m]."""
        return self.size[2] if self.size else float(self.height or 0.0)

    def extents(self) -> tuple[float, float, float]:
        """Its bounding box in its own frame [m] (a mug's without the handle)."""
        if self.size:
            return self.size
        r = float(self.radius or 0.0)
        return (2 * r, 2 * r, self.tall())


class BoardPlacement(BaseModel):
    """A ChArUco board (perception.charuco's default) lying face up on the table."""

    model_config = ConfigDict(extra="forbid")
    origin: tuple[float, float] = Field(description="x, y of its origin corner in WAIST [m]")
    yaw_deg: float = Field(0.0, description="its x axis from WAIST x [deg]")


class CameraPlacement(BaseModel):
    """Where the cell's RGB-D camera stands (WAIST) and the point it looks at [m]."""

    model_config = ConfigDict(extra="forbid")
    position: tuple[float, float, float] = (1.00, 0.06, 0.40)  # across the table
    look_at: tuple[float, float, float] = (0.40, 0.07, -0.12)  # back at HIRO


Unit = Annotated[float, Field(ge=0.0, le=1.0)]


class Look(BaseModel):
    """The light and the table's colour the camera sees the world in."""

    model_config = ConfigDict(extra="forbid")
    light_position: tuple[float, float, float] = (0.4, 0.0, 2.0)
    light: Unit = 0.6  # its diffuse grey level
    ambient: Unit = 0.1
    table_rgba: tuple[Unit, Unit, Unit, Unit] = (0.5, 0.5, 0.5, 1.0)


class WorldSpec(BaseModel):
    """A world file."""

    model_config = ConfigDict(extra="forbid")
    table: TableSpec = TableSpec()
    objects: list[ObjectSpec] = Field(default_factory=list)
    board: BoardPlacement | None = None
    camera: CameraPlacement = CameraPlacement()
    look: Look = Look()


class WorldError(ValueError):
    """A world file that cannot be built; the message names the file and the field."""


def load_world(path: Path) -> WorldSpec:
    """Read a world file.

    Raises:
        WorldError: missing, not JSON, or a field out of range (named).
    """
    try:
        return WorldSpec.model_validate(json.loads(path.read_text()))
    except OSError as err:
        raise WorldError(f"{path}: cannot read: {err.strerror}") from None
    except json.JSONDecodeError as err:
        raise WorldError(f"{path}: not valid JSON: {err.msg} at line {err.lineno}") from None
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise WorldError(f"{path}: {where}: {first['msg']}") from None


def _base_heights(world: WorldSpec) -> dict[str, float]:
    """Each object's base height above the table top [m] (stacks resolved)."""
    by_id = {o.id: o for o in world.objects}
    base: dict[str, float] = {}

    def of(o: ObjectSpec, seen: tuple[str, ...] = ()) -> float:
        if o.id in base:
            return base[o.id]
        if o.on is None:
            base[o.id] = 0.0
        elif o.on not in by_id or o.on in seen:
            raise WorldError(f"objects.{o.id}.on: no object {o.on!r} to stand on")
        else:
            under = by_id[o.on]
            base[o.id] = of(under, (*seen, o.id)) + under.tall()
        return base[o.id]

    for o in world.objects:
        of(o)
    return base


def _add_object(spec: mujoco.MjSpec, o: ObjectSpec, z: float) -> None:
    yaw = math.radians(o.yaw_deg)
    body = spec.worldbody.add_body(
        name=o.id, pos=[*o.position, z], quat=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    )
    body.add_freejoint(name=f"{o.id}/free")
    geoms = []
    if o.shape in ("box", "toy"):
        if o.size is None:
            raise WorldError(f"objects.{o.id}: a {o.shape} needs size")
        if o.shape == "box":
            geoms.append(body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=np.divide(o.size, 2)))
        else:
            geoms += _toy(body, o.size)
    else:
        if o.radius is None or o.height is None:
            raise WorldError(f"objects.{o.id}: a {o.shape} needs radius and height")
        r, h = o.radius, o.height
        if o.shape == "cylinder":
            geoms.append(body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, h / 2, 0]))
        elif o.shape == "can":
            geoms.append(_can(spec, body, f"{o.id}/can", r, h))
        else:
            geoms += {"mug": _mug, "bottle": _bottle, "bowl": _bowl}[o.shape](body, r, h)
    for g in geoms:  # its friction, not the pads' or the table's, decides its contacts
        g.condim, g.friction, g.priority = 4, [o.friction, 0.005, 0.0001], 1
        g.solref = [0.002, 1.0]
        g.rgba = list(o.rgba)
    total = sum(_volume(g, o) for g in geoms)
    for g in geoms:
        g.mass = o.mass * _volume(g, o) / total


def _vessel(body: mujoco.MjsBody, base: float, rim: float, h: float) -> list:
    """An open vessel: a base and MUG_SEGMENTS wall boxes (origin at mid-height).

    The base's radius is ``base``; the wall leans out to ``rim`` at the top, upright when the
    two are equal.
    """
    geoms = [
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[base, MUG_WALL / 2, 0],
                      pos=[0, 0, -h / 2 + MUG_WALL / 2])
    ]  # fmt: skip
    tilt = math.atan2(rim - base, h)  # of the wall from the vertical
    half_chord = rim * math.tan(math.pi / MUG_SEGMENTS) + MUG_WALL / 2
    mid = (base + rim) / 2 - MUG_WALL / 2
    for k in range(MUG_SEGMENTS):
        a = 2 * math.pi * k / MUG_SEGMENTS
        turn, lean, quat = np.zeros(4), np.zeros(4), np.zeros(4)
        mujoco.mju_axisAngle2Quat(turn, [0, 0, 1], a)
        mujoco.mju_axisAngle2Quat(lean, [0, 1, 0], tilt)
        mujoco.mju_mulQuat(quat, turn, lean)
        geoms.append(
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[MUG_WALL / 2, half_chord, h / 2 / math.cos(tilt)],
                pos=[mid * math.cos(a), mid * math.sin(a), 0],
                quat=quat,
            )
        )
    return geoms


def _mug(body: mujoco.MjsBody, r: float, h: float) -> list:
    """An open mug: an upright vessel and a handle (origin at mid-height)."""
    geoms = _vessel(body, r, r, h)
    geoms.append(
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.005, 0, 0],
                      fromto=[r, 0, h * 0.3, r + 0.025, 0, 0.0])
    )  # fmt: skip
    geoms.append(
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.005, 0, 0],
                      fromto=[r + 0.025, 0, 0.0, r, 0, -h * 0.3])
    )  # fmt: skip
    return geoms


def _bottle(body: mujoco.MjsBody, r: float, h: float) -> list:
    """A bottle: a body 70 % of its height, a shoulder and a neck (origin at mid-height)."""
    parts = ((r, 0.0, 0.7), (0.6 * r, 0.7, 0.1), (0.35 * r, 0.8, 0.2))  # radius, from, height
    return [
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, part * h / 2, 0],
                      pos=[0, 0, -h / 2 + (start + part / 2) * h])
        for radius, start, part in parts
    ]  # fmt: skip


def _toy(body: mujoco.MjsBody, size: tuple[float, float, float]) -> list:
    """A toy aeroplane filling ``size`` (origin at its box's centre): no box or cylinder.

    A fuselage along x on the table, a wing across it on top and a tail fin rising at the
    back: the kind of object perception must wrap in one envelope, not fit.
    """
    length, span, tall = size
    parts = (  # half sizes, centre (from the box's bottom-back corner line)
        ((length / 2, 0.11 * span, 0.225 * tall), (0.0, 0.0, 0.225 * tall)),
        ((0.15 * length, span / 2, 0.05 * tall), (0.1 * length, 0.0, 0.5 * tall)),
        ((0.075 * length, 0.02 * span, 0.225 * tall), (-0.425 * length, 0.0, 0.775 * tall)),
    )
    return [
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half),
                      pos=[x, y, z - tall / 2])
        for half, (x, y, z) in parts
    ]  # fmt: skip


def _bowl(body: mujoco.MjsBody, r: float, h: float) -> list:
    """An open bowl: a base BOWL_BASE of the rim and a wall flaring out to the rim."""
    return _vessel(body, BOWL_BASE * r, r, h)


def _can(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, r: float, h: float):
    """A tapered can: a convex mesh ``name`` from radius ``r`` at its base to TAPER r at its top."""
    ring = [
        (radius * math.cos(a), radius * math.sin(a), z)
        for radius, z in ((r, -h / 2), (TAPER * r, h / 2))
        for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)
    ]
    spec.add_mesh(name=name, uservert=np.ravel(ring).tolist())
    return body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name)


def _volume(g, o: ObjectSpec) -> float:
    """A geom's volume [m^3], for the object's mass to be shared by volume."""
    s = g.size
    if g.type == mujoco.mjtGeom.mjGEOM_BOX:
        return 8 * s[0] * s[1] * s[2]
    if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return math.pi * s[0] ** 2 * 2 * s[1]
    if g.type == mujoco.mjtGeom.mjGEOM_MESH:  # the can: a frustum
        r, h = float(o.radius or 0.0), float(o.height or 0.0)
        return math.pi * h / 3 * r * r * (1 + TAPER + TAPER**2)
    return math.pi * s[0] ** 2 * 0.03  # a handle's capsule, about 3 cm long


def build(
    world: WorldSpec, camera: tuple[np.ndarray, float, int, int] | None = None
) -> tuple[mujoco.MjModel, dict[str, float]]:
    """The cell's MuJoCo model of ``world``, and HIRO's home pose by joint name [rad].

    With ``camera`` (a 4x4 pose in MuJoCo axes, fovy [deg], width, height [px]) the model holds
    the cell's RGB-D camera as CAMERA, and the world's light and a floor to see it by.

    Raises:
        WorldError: an object without its dimensions, or standing on one that is not there.
    """
    spec = mujoco.MjSpec.from_file(str(ROBOT_XML))
    hinge = [j.name for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE]
    home = dict(zip(hinge, spec.keys[0].qpos, strict=True))
    spec.delete(spec.keys[0])  # it predates the objects' free joints
    if camera is not None:
        pose, fovy, width, height = camera
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(pose[:3, :3]).ravel())
        spec.worldbody.add_camera(name=CAMERA, pos=pose[:3, 3].tolist(), quat=quat, fovy=fovy)
        spec.visual.global_.offwidth, spec.visual.global_.offheight = width, height
        look = world.look
        spec.visual.headlight.ambient = [look.ambient] * 3
        spec.worldbody.add_light(
            pos=list(look.light_position), dir=[0.4 - look.light_position[0],
            0.1 - look.light_position[1], -0.12 - look.light_position[2]],
            diffuse=[look.light] * 3,
        )  # fmt: skip
        spec.worldbody.add_geom(
            type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 1], pos=[0.3, 0, -0.97],
            rgba=[0.3, 0.32, 0.35, 1],
        )  # fmt: skip
    spec.option.timestep = TIMESTEP
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC  # grasping: no slip under soft contacts
    spec.option.impratio = 10.0
    t = world.table
    table = spec.worldbody.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[t.size[0] / 2, t.size[1] / 2, 0.02], pos=[*t.center, t.height - 0.02],
    )  # fmt: skip
    table.friction, table.rgba = [0.8, 0.005, 0.0001], list(world.look.table_rgba)
    if world.board is not None:
        b = world.board
        z = t.height + BOARD_THICKNESS
        add_board(spec, BoardSpec(), board_on_table(*b.origin, math.radians(b.yaw_deg), z))
    base = _base_heights(world)
    for o in world.objects:
        _add_object(spec, o, t.height + base[o.id] + o.tall() / 2 + 1e-4)
    for name in ("lhand1_collision", "lhand3_collision"):  # flat pads
        pad = spec.geom(name)
        pad.fromto = [np.nan] * 6
        pad.type = mujoco.mjtGeom.mjGEOM_BOX
        pad.pos = [-PAD_LENGTH / 2, 0.0, 0.0]
        pad.size = [PAD_LENGTH / 2, PAD_THICKNESS, PAD_WIDTH / 2]
    for i in range(4):
        g = spec.geom(f"lhand{i}_collision")
        g.condim, g.friction, g.solref = 4, [1.0, 0.005, 0.0001], [0.002, 1.0]
    for distal, proximal in ((1, 0), (3, 2)):  # hironx turns the distal joints against them
        eq = spec.add_equality(
            type=mujoco.mjtEq.mjEQ_JOINT, name1=HAND_JOINTS[distal], name2=HAND_JOINTS[proximal]
        )
        eq.data[:5] = [0.0, -1.0, 0.0, 0.0, 0.0]
        eq.solref = [0.002, 1.0]
    for j in spec.joints:
        if j.type == mujoco.mjtJoint.mjJNT_HINGE and j.name not in HAND_JOINTS:
            j.armature = FOLLOWER_ARMATURE
    return spec.compile(), home


class Cell:
    """The simulated cell: physics stepped at TIMESTEP, the arm following its joint targets.

    Args:
        world: what stands on the table.
    """

    def __init__(self, world: WorldSpec) -> None:
        self.spec = world
        self.model, home = build(world)
        m = self.model
        self.data = mujoco.MjData(m)
        for name, value in home.items():
            self.data.qpos[m.joint(name).qposadr[0]] = value
        self.data.ctrl[:] = [home[m.actuator(a).name] for a in range(m.nu)]
        self._arm_qpos = np.array([m.joint(n).qposadr[0] for n in ARM_JOINTS])
        self._arm_dof = np.array([m.joint(n).dofadr[0] for n in ARM_JOINTS])
        self._followers = [
            j for j in range(m.njnt)
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and m.joint(j).name not in HAND_JOINTS
        ]  # fmt: skip
        self._hold = self.data.qpos[m.jnt_qposadr[self._followers]].copy()
        self._arm_in_hold = [self._followers.index(m.joint(n).id) for n in ARM_JOINTS]
        self._fingers = [m.actuator(n).id for n in HAND_JOINTS]
        # every servo but the fingers' is held at its joint's followed angle
        self._servos = [k for k in range(m.nu) if k not in self._fingers]
        self._servo_in_hold = [self._followers.index(m.actuator_trnid[k, 0]) for k in self._servos]
        self._finger_qpos = np.array([m.joint(n).qposadr[0] for n in HAND_JOINTS])
        objects = {m.body(o.id).id: o.id for o in world.objects}
        self._owner = {  # a geom's object, "table", or None for the robot's and the board's
            g: objects.get(int(m.geom_bodyid[g]), "table" if m.geom(g).name == "table" else None)
            for g in range(m.ngeom)
        }
        self._robot = {
            g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and m.geom_bodyid[g] not in objects
        }
        #: Robot contacts with the table or an object other than the target, and the target's
        #: with other objects, deeper than TOUCH [m]: (robot geom or "target", other, depth)
        #: of each physics step that had one.
        self.collisions: list[tuple[str, str, float]] = []
        self.time = 0.0
        mujoco.mj_forward(m, self.data)

    @property
    def arm_q(self) -> np.ndarray:
        """The left arm's joints [rad]."""
        return self.data.qpos[self._arm_qpos].copy()

    @property
    def fingers(self) -> np.ndarray:
        """The four finger joints [rad], in HAND_JOINTS order."""
        return self.data.qpos[self._finger_qpos].copy()

    def command_fingers(self, proximal: float, effort: float) -> None:
        """Drive the fingers towards proximal angle ``proximal`` [rad] with ``effort`` [%]."""
        torque = FINGER_TORQUE * effort / 100.0
        for k, sign in zip(self._fingers, (1.0, -1.0, -1.0, 1.0), strict=True):
            self.data.ctrl[k] = sign * proximal
            self.model.actuator_forcerange[k] = (-torque, torque)
            self.model.actuator_forcelimited[k] = 1

    def step(self, arm_q: np.ndarray) -> None:
        """One physics step with the arm moved to ``arm_q`` [rad] along the way."""
        m, d = self.model, self.data
        hold = self._hold.copy()
        before = hold[self._arm_in_hold].copy()
        hold[self._arm_in_hold] = arm_q
        d.qpos[m.jnt_qposadr[self._followers]] = hold
        d.qvel[m.jnt_dofadr[self._followers]] = 0.0
        d.qvel[self._arm_dof] = (np.asarray(arm_q) - before) / m.opt.timestep
        d.ctrl[self._servos] = hold[self._servo_in_hold]
        mujoco.mj_step(m, d)
        self._hold = hold
        self.time += m.opt.timestep
        self._record_contacts()

    def _record_contacts(self) -> None:
        """Note the step's deepest unwanted contact.

        That is one of the robot with the table or an object other than the target, or of the
        target with another object (it was pushed into it, or dragged across it).
        """
        d, worst = self.data, None
        for k in range(d.ncon):
            a, b, depth = int(d.contact.geom1[k]), int(d.contact.geom2[k]), -d.contact.dist[k]
            if depth <= TOUCH:
                continue
            if (a in self._robot) != (b in self._robot):
                robot, other = (a, b) if a in self._robot else (b, a)
                hit = (self.model.geom(robot).name, self._owner[other])
                if hit[1] in (None, "target"):
                    continue
            elif "target" in (self._owner[a], self._owner[b]):
                other = self._owner[b] if self._owner[a] == "target" else self._owner[a]
                if other in (None, "table", "target"):
                    continue
                hit = ("target", other)
            else:
                continue
            if worst is None or depth > worst[2]:
                worst = (*hit, float(depth))
        if worst is not None:
            self.collisions.append(worst)

    def site_pose(self, name: str) -> np.ndarray:
        """A site's 4x4 pose in WAIST (the wrist camera's: MuJoCo camera axes)."""
        T = np.eye(4)
        T[:3, :3] = self.data.site(name).xmat.reshape(3, 3)
        T[:3, 3] = self.data.site(name).xpos
        return T

    def pose(self, oid: str) -> np.ndarray:
        """An object's position [m] and quaternion [w x y z]: the world's truth."""
        body = self.model.body(oid).id
        return np.concatenate([self.data.xpos[body], self.data.xquat[body]])
