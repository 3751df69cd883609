"""Grasp physics: a copy of the twin in which the target is a free body the hand can lift.

The twin the servo loop uses is kinematic (objects are fixed, the robot is placed at measured
joint states). Whether closing the hand would hold the object is a question for dynamics, so
this copy of the same scene makes the target a free body with a plausible mass and friction,
drives the fingers by their position actuators under a torque limit (the hand's effort), and
moves the arm exactly along the commanded joint path (the real arm's servo is far stiffer than
a held object can push back).

Two modelling choices keep the pinch honest. Each distal joint is coupled to its proximal one,
so the pads stay parallel as the hand's width command intends: four independent position
servos would leave a distal joint at the angle of the commanded (narrower) width once its
proximal joint meets the object, splaying the pads and squeezing the object out upwards. And
the pads are flat boxes here (capsules in the kinematic twin), so a pinch is face on face.
It records what a grasp check needs: the object's pose and every contact the robot makes
with something other than the target under its fingers.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from perception import Scene

from .robot import ARM_JOINTS, CAMERA_NAME, FINGER_JOINTS, HOME_KEY
from .world import build_spec, robot_mask, robot_touches

FINGER_GEOMS = tuple(f"lhand{i}_collision" for i in range(4))
#: Finger joint torque at 100 % effort [N m] (not published for HIRO; about 20 N at the pads).
FINGER_TORQUE = 1.0
#: Densities [kg/m^3]: a box as cardboard with contents, a cylinder as a filled can.
DENSITY = {"box": 400.0, "cylinder": 1000.0}
#: Sliding, torsional and rolling friction of pads and target; condim 4 adds the torsional part,
#: which stops a held object spinning about the pads' normal.
FRICTION = (1.0, 0.005, 0.0001)
#: Contact time constant of pads and target [s]: MuJoCo's default (20 ms) lets a light object
#: sink centimetres into the pads under a few newtons; 2 ms keeps it under a millimetre.
CONTACT_SOLREF = (0.002, 1.0)
#: The pads in the physics copy: boxes as long and thick as the distal capsules (with their
#: rounded tip) and as wide, so a pinch is a face on a face, not a line on a corner.
PAD_LENGTH, PAD_THICKNESS, PAD_WIDTH = 0.026, 0.007, 0.014  # [m]
#: Armature of every joint that follows the path [kg m^2]: immovable by any contact.
ARM_ARMATURE = 1e4
#: Contacts shallower than this are resting touch, not a collision [m].
TOUCH_TOLERANCE = 0.0005


class Contact(NamedTuple):
    """A contact of the robot: its geom, the other geom, the depth [m]."""

    robot: str
    other: str
    depth: float


class GraspPhysics:
    """The scene with a free target, HIRO's fingers actuated and its arm following a path.

    Args:
        scene: the scene as it really is (for a prediction: the twin's; for the error study:
            the perturbed truth).
        arm_q: the left arm's joint angles to start from [rad].
        fingers: the finger joints to start from [rad], in FINGER_JOINTS order.
        timestep: physics step [s]; 1 ms keeps finger contacts stiff and stable.
    """

    def __init__(
        self, scene: Scene, arm_q: np.ndarray, fingers: np.ndarray, timestep: float = 0.001
    ) -> None:
        spec = build_spec(scene)
        spec.option.timestep = timestep
        # MuJoCo's advice for grasping: elliptic friction cones with a high impedance ratio,
        # so friction does not slip under the soft contacts' default compliance.
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10.0
        target = scene.target
        body = spec.body(target.id)
        body.add_freejoint(name=f"{target.id}/free")
        geom = spec.geom(target.id)
        geom.density = DENSITY[target.kind]
        for name in FINGER_GEOMS[1::2]:  # the pads' flat faces (capsules in the kinematic twin)
            pad = spec.geom(name)
            pad.fromto = [np.nan] * 6
            pad.type = mujoco.mjtGeom.mjGEOM_BOX
            pad.pos = [-PAD_LENGTH / 2, 0.0, 0.0]
            pad.size = [PAD_LENGTH / 2, PAD_THICKNESS, PAD_WIDTH / 2]
        for g in (geom, *(spec.geom(n) for n in FINGER_GEOMS)):
            g.condim, g.friction, g.solref = 4, list(FRICTION), list(CONTACT_SOLREF)
        for distal, proximal in ((1, 0), (3, 2)):  # the pads stay parallel
            eq = spec.add_equality(
                type=mujoco.mjtEq.mjEQ_JOINT,
                name1=FINGER_JOINTS[distal],
                name2=FINGER_JOINTS[proximal],
            )
            eq.data[:5] = [0.0, -1.0, 0.0, 0.0, 0.0]  # q_distal = -q_proximal
            eq.solref = list(CONTACT_SOLREF)
        for key in spec.keys:
            if key.name == HOME_KEY:
                key.qpos = [*key.qpos, *target.position, *target.quaternion]
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        mujoco.mj_resetDataKeyframe(m, self.data, m.key(HOME_KEY).id)
        self.target = target.id
        self._target_body = m.body(target.id).id
        self._target_geom = m.geom(target.id).id
        self._finger_geoms = frozenset(m.geom(n).id for n in FINGER_GEOMS)
        self._is_robot = robot_mask(m)
        self._is_finger = np.isin(np.arange(m.ngeom), list(self._finger_geoms))
        fixed = [
            j
            for j in range(m.njnt)
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and m.joint(j).name not in FINGER_JOINTS
        ]
        self._fixed_qpos = m.jnt_qposadr[fixed].copy()
        self._fixed_dof = m.jnt_dofadr[fixed].copy()
        # Within one step a contact would still accelerate the arm (the fingers then shake with
        # it and pump the object out of the pinch); this inertia makes the path exact.
        m.dof_armature[self._fixed_dof] = ARM_ARMATURE
        self._arm_qpos = np.array([int(m.joint(n).qposadr[0]) for n in ARM_JOINTS])
        self._arm_dof = np.array([int(m.joint(n).dofadr[0]) for n in ARM_JOINTS])
        self._finger_act = np.array([m.actuator(n).id for n in FINGER_JOINTS])
        self._finger_qpos = np.array([int(m.joint(n).qposadr[0]) for n in FINGER_JOINTS])
        self._site = m.site(CAMERA_NAME).id
        self._pose = self.data.qpos[self._fixed_qpos].copy()
        self._pose[np.searchsorted(self._fixed_qpos, self._arm_qpos)] = arm_q
        self.data.qpos[self._fixed_qpos] = self._pose
        self.data.qpos[self._finger_qpos] = fingers
        self.set_fingers(np.asarray(fingers, dtype=float), 100.0)
        mujoco.mj_forward(m, self.data)
        self.collisions: list[Contact] = []
        self.time = 0.0

    @property
    def arm_q(self) -> np.ndarray:
        """The arm's joint angles now [rad]."""
        return self.data.qpos[self._arm_qpos].copy()

    @property
    def fingers(self) -> np.ndarray:
        """The finger joints now [rad]."""
        return self.data.qpos[self._finger_qpos].copy()

    def set_fingers(self, angles: np.ndarray, effort: float) -> None:
        """Drive the fingers towards ``angles`` [rad] with ``effort`` [%] of their torque."""
        torque = FINGER_TORQUE * effort / 100.0
        self.data.ctrl[self._finger_act] = angles
        limits = np.array([[-torque, torque], [0.0, 0.0]] * 2)  # distal joints: coupled
        self.model.actuator_forcerange[self._finger_act] = limits
        self.model.actuator_forcelimited[self._finger_act] = 1

    def move(self, q_to: np.ndarray, duration: float) -> None:
        """Move the arm linearly in joint space to ``q_to`` [rad] over ``duration`` [s].

        Every state the path passes through is checked for collisions once: a step's own
        forward pass finds the contacts of the state the step before left (the arm pinned to
        the path), and one forward pass after the last step those of the end. A forward pass
        after every step found the same contacts and took two fifths of a grasp's prediction.
        """
        q_from = self.arm_q
        steps = max(1, round(duration / self.model.opt.timestep))
        velocity = (np.asarray(q_to) - q_from) / (steps * self.model.opt.timestep)
        arm = np.searchsorted(self._fixed_qpos, self._arm_qpos)
        for k in range(1, steps + 1):
            self._pose[arm] = q_from + (np.asarray(q_to) - q_from) * k / steps
            self.data.qvel[self._fixed_dof] = 0.0
            self.data.qvel[self._arm_dof] = velocity
            mujoco.mj_step(self.model, self.data)
            if k > 1:  # the state step k - 1 left; the move's start was its caller's end
                self._record_collisions()
            self.data.qpos[self._fixed_qpos] = self._pose
            self.time += self.model.opt.timestep
        mujoco.mj_forward(self.model, self.data)  # the end: poses and contacts for the reads
        self._record_collisions()

    def wait(self, duration: float) -> None:
        """Let ``duration`` [s] pass with the arm still."""
        self.move(self.arm_q, duration)

    def object_pose(self) -> np.ndarray:
        """The target's 4x4 pose in WAIST."""
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self._target_body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self._target_body]
        return T

    def hand_pose(self) -> np.ndarray:
        """The wrist camera's 4x4 pose in WAIST (the palm)."""
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self._site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self._site]
        return T

    def finger_contacts(self) -> int:
        """How many finger geoms touch the target now."""
        touching = set()
        for c in self.data.contact[: self.data.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if self._target_geom in pair:
                touching |= pair & self._finger_geoms
        return len(touching)

    def _record_collisions(self) -> None:
        """Note the robot's contacts but the pinch, deeper than TOUCH_TOLERANCE."""
        spared = (self._is_finger, self._target_geom)
        for robot, other, depth in robot_touches(
            self.data, self._is_robot, TOUCH_TOLERANCE, spared
        ):
            self.collisions.append(
                Contact(self.model.geom(robot).name, self.model.geom(other).name, depth)
            )
