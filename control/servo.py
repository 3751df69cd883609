"""The servo loop: joint state -> twin -> wrist render -> policy -> mediation -> QP -> command.

The real robot has no wrist camera: the twin renders the view from the measured joint state
(paper §3.1). The loop stops on convergence (image close to the goal and the step small), on a
contact between the robot and the table or an obstacle, on an infeasible QP, or at the step
limit, and always says which. Ctrl-C stops it too: the arm is told to hold, and the run so far
travels with the interrupt (:class:`Interrupted`) so that the caller can still write it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from drivers.base import Driver
from drivers.errors import DriverError, DriverLost
from perception.geometry import rotvec
from twin.avoid import hand_clearance
from twin.camera import MJ_TO_CV, CameraRenderer, project
from twin.goal import target_reference
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS, CAMERA_NAME
from twin.sphere import sphere_points
from twin.telemetry import NullTelemetry
from twin.world import World

from .config import ServoConfig
from .mediation import Mediation, mediate
from .policies.base import Policy
from .qp import FieldOfView, JointLimits, QPFilter, StepLimit, build_filter_qp
from .telemetry import ServoTelemetry
from .tick import Tick

CV_TWIST = np.kron(np.eye(2), MJ_TO_CV)  # MuJoCo-camera twist -> OpenCV-camera twist


class ServoStatus(StrEnum):
    """How a servo run ended: what decisions read (the reason only describes it)."""

    converged = "converged"
    step_limit = "step-limit"
    contact = "contact"
    qp_infeasible = "qp-infeasible"
    driver_lost = "driver-lost"
    interrupted = "interrupted"


class ServoResult(NamedTuple):
    """How a run ended."""

    status: ServoStatus
    reason: str
    ticks: list[Tick]
    first_image: np.ndarray
    final_image: np.ndarray


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run (SIGTERM too, in ``control servo`` and ``pick``), with the run so far.

    Still a KeyboardInterrupt, so that what writes no run folder (the evaluation protocol)
    stops as before; a run's writer catches it and keeps the steps a real robot took.

    Args:
        result: the run until then, its status "interrupted" (a ServoResult or a PickResult).
    """

    def __init__(self, result: NamedTuple) -> None:
        super().__init__(result.reason)
        self.result = result


def hold_after_interrupt(driver: Driver) -> str:
    """Tell the arm to stop where it is; what became of that, for the run's reason.

    The driver's watchdog holds the arm anyway once commands stop; this holds it at once.
    """
    try:
        driver.hold()
    except DriverError as err:
        return f"no hold could be sent ({err})"
    return "the arm was told to hold where it is"


def stalled(remaining: list[float], window: int, progress: float) -> bool:
    """Whether the distance still to go has shrunk by less than ``progress`` over ``window`` steps.

    Eq. (3) relaxes t_g only when the chosen direction points away from the goal; a hand that
    slides along an obstacle's cone keeps a positive component towards the goal and never
    triggers it. The policy's own |v_g,xyz| not shrinking is the same deadlock, seen by any
    policy (no ground truth needed).
    """
    if window <= 0 or len(remaining) <= window:
        return False
    return remaining[-1] > (1.0 - progress) * remaining[-1 - window]


def pose_error(current: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error [m] and rotation-vector error [rad], both in WAIST axes."""
    rot = rotvec(current[:3, :3] @ goal[:3, :3].T)
    return current[:3, 3] - goal[:3, 3], rot


class ServoLoop:
    """Everything one run needs, built once: renderer, QP, constraints.

    Args:
        world: the twin.
        kin: the camera's kinematics.
        policy: where v_g and G come from.
        goal_q: the goal joint angles [rad].
        goal_pose: 4x4 goal camera pose.
        config: gains and thresholds.
    """

    def __init__(
        self,
        world: World,
        kin: ArmKinematics,
        policy: Policy,
        goal_q: np.ndarray,
        goal_pose: np.ndarray,
        config: ServoConfig,
        telemetry: NullTelemetry | None = None,
    ) -> None:
        self.world, self.kin, self.policy, self.config = world, kin, policy, config
        self.telemetry = ServoTelemetry(telemetry)
        self.goal_pose = goal_pose
        self.camera = CameraRenderer(world.model, CAMERA_NAME, config.width, config.height)
        q_now = world.arm_q
        world.set_arm(goal_q)
        self.goal_image = self.camera.rgb(world.data)
        self.clearance = hand_clearance(world)
        world.set_arm(q_now)
        self.limits = JointLimits(kin.lower, kin.upper, config.joint_margin)
        self.step = StepLimit(kin.velocity, config.period, config.velocity_scale)
        self.fov = FieldOfView(self.camera.intrinsics, config.fov_margin)
        self.qp = QPFilter()
        self.reference = target_reference(world)
        self.telemetry.start(world, self.goal_image, self.camera.intrinsics)

    def scaled(self, v_g: np.ndarray) -> np.ndarray:
        """The gain applied to v_g, then shrunk uniformly to the per-step caps."""
        v = self.config.gain * np.asarray(v_g, dtype=float)
        ratio = max(
            np.linalg.norm(v[:3]) / self.config.max_translation,
            np.linalg.norm(v[3:]) / self.config.max_rotation,
            1.0,
        )
        return v / ratio

    def mediated(
        self, v_g: np.ndarray, safety: Callable[[], np.ndarray], threshold: float
    ) -> tuple[Mediation, np.ndarray | None]:
        """The step from v_g: eq. (2)-(3) unless no obstacle is within the hand's reach.

        The goal pose touches nothing. While the hand's sweep to it, as v_g estimates it (grown
        by ``clear_scale`` for the estimate's error), stays ``clear_margin`` inside the goal's
        clearance, no direction the hand takes can reach an obstacle, and a detour eq. (1)
        asks for (it weighs directions, not distances) only costs steps: near a clear goal
        v_g passes unchanged, and G is not computed (None).
        """
        cfg = self.config
        reach = np.linalg.norm(v_g[:3]) + self.clearance.radius * np.linalg.norm(v_g[3:])
        if cfg.clear_scale * reach + cfg.clear_margin < self.clearance.distance:
            return Mediation(self.scaled(v_g), -1, threshold, False), None
        g = safety()
        return mediate(self.scaled(v_g), g, sphere_points(), threshold, cfg.epsilon), g

    def close(self) -> None:
        """Free the renderer."""
        self.camera.close()

    def run(self, driver: Driver, on_tick=None) -> ServoResult:
        """Servo until converged, stopped or out of iterations.

        Args:
            driver: anything with ``read_state``, ``send_command`` and ``advance`` (the
                in-process mock, or :class:`drivers.client.BusDriver` over zenoh).
            on_tick: called with each :class:`Tick` (progress lines, telemetry).

        Raises:
            Interrupted: Ctrl-C; the arm was told to hold, the ticks so far are its result's.
        """
        cfg, world = self.config, self.world
        threshold = cfg.threshold
        ticks: list[Tick] = []
        remaining: list[float] = []  # |v_g,xyz| per step: the policy's own distance to go
        best = (np.inf, 0)  # the closest image match so far, and its iteration
        first = final = None
        try:
            for it in range(cfg.max_iterations):
                t0 = time.perf_counter()
                try:
                    q = driver.read_state()
                except DriverLost as err:
                    return ServoResult(ServoStatus.driver_lost, str(err), ticks, first, final)
                world.set_arm(q)
                contacts = world.robot_contacts()
                if contacts:
                    robot, other, depth = contacts[0]
                    return ServoResult(
                        ServoStatus.contact,
                        f"{robot} touches {other} ({depth * 1000:.1f} mm deep)",
                        ticks,
                        first,
                        final,
                    )
                t1 = time.perf_counter()
                image = self.camera.rgb(world.data)
                first = image if first is None else first
                final = image
                t2 = time.perf_counter()
                out = self.policy.act(image, self.goal_image, world)
                t3 = time.perf_counter()
                med, safety = self.mediated(out.v_g, out.safety, threshold)
                threshold = med.threshold
                remaining.append(float(np.linalg.norm(out.v_g[:3])))
                if stalled(remaining, cfg.stall_window, cfg.stall_progress):
                    threshold += cfg.epsilon  # eq. (3)'s relaxation, for a deadlock it cannot see
                cam = world.camera_pose()
                u, v, depth = project(self.reference, cam, self.camera.intrinsics)[0]
                J = self.kin.jacobian(q, local=True)
                problem = build_filter_qp(
                    med.v,
                    J,
                    self.limits.bounds(q),
                    self.step.bounds(),
                    self.fov.constraint(np.array([u, v]), depth, CV_TWIST @ J),
                )
                res = self.qp.solve(problem)
                t4 = time.perf_counter()
                sent = None
                if res.ok:
                    try:
                        sent = driver.send_command(ARM_JOINTS, q + res.dq, cfg.period)
                    except DriverLost as err:
                        return ServoResult(ServoStatus.driver_lost, str(err), ticks, first, final)
                t5 = time.perf_counter()
                err_p, err_r = pose_error(cam, self.goal_pose)
                twist = J @ res.dq
                diff = float(np.abs(image.astype(np.int16) - self.goal_image).mean())
                tick = Tick(
                    it,
                    tuple(err_p * 1000),
                    tuple(np.degrees(err_r)),
                    float(np.linalg.norm(twist[:3]) * 1000),
                    float(np.degrees(np.linalg.norm(twist[3:]))),
                    diff,
                    threshold,
                    res.reason,
                    tuple(q),
                    tuple(q) if sent is None else sent.position,
                    0 if sent is None else sent.sequence,
                    (t2 - t1) * 1000,
                    (t3 - t2) * 1000,
                    (t4 - t3) * 1000,
                    (t1 - t0 + t5 - t4) * 1000,
                )
                t6 = time.perf_counter()
                g_max = sphere_points()[med.point] if med.point >= 0 else None
                self.telemetry.tick(it, world, image, tick, med.v, safety, g_max)
                tick = tick._replace(telemetry_ms=(time.perf_counter() - t6) * 1000)
                ticks.append(tick)
                if on_tick is not None:
                    on_tick(tick)
                if not res.ok:
                    return ServoResult(ServoStatus.qp_infeasible, res.reason, ticks, first, final)
                if (
                    np.linalg.norm(twist[:3]) < cfg.stop_translation
                    and np.linalg.norm(twist[3:]) < cfg.stop_rotation
                    and diff < cfg.stop_image
                ):
                    return ServoResult(
                        ServoStatus.converged,
                        f"converged in {it + 1} iterations",
                        ticks,
                        first,
                        final,
                    )
                best = min(best, (diff, it))
                settled = cfg.settle_window and it - best[1] >= cfg.settle_window
                if settled and diff < cfg.stop_image:
                    return ServoResult(
                        ServoStatus.converged,
                        f"settled in {it + 1} iterations: the image matches and came no closer in "
                        f"{cfg.settle_window}",
                        ticks,
                        first,
                        final,
                    )
                driver.advance(cfg.period)
            return ServoResult(
                ServoStatus.step_limit,
                f"not converged after {cfg.max_iterations} iterations",
                ticks,
                first,
                final,
            )
        except KeyboardInterrupt as err:
            held = hold_after_interrupt(driver)
            reason = f"stopped by the user at servo iteration {len(ticks)}; {held}"
            raise Interrupted(
                ServoResult(ServoStatus.interrupted, reason, ticks, first, final)
            ) from err
