"""The whole pick: approach from where the arm is, servo, final approach, close, lift, hold.

Every motion goes to the driver as position commands, one per servo period, through the
driver's safety clamp; the hand through ``send_hand``. The twin's physics copy predicts the
grasp (:class:`control.grasp.Prediction`): the descent before the arm goes down, the close,
the lift and the hold while it goes down, before the hand closes. After the close the
fingers say what they hold (:func:`felt`): nothing, or something that slips. At the end
of every phase the pick checks that the arm did what it was told: the measured joints where the
phase left them (within :data:`ARM_TOLERANCE`), the fingers at the pre-grasp width before and
after the descent, and none of its commands dropped by the driver; otherwise it stops
``arm-fault``, never ``grasped``. While it plans or predicts, the driver is
kept commanded where the arm stands (:meth:`drivers.base.Driver.keep_alive`), so a normal pick
never trips the driver's watchdog. Ctrl-C in any phase tells the arm to hold and raises
:class:`control.servo.Interrupted` with the pick so far.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from drivers.base import Driver
from drivers.errors import DriverError, DriverLost
from drivers.hand import HAND_OPEN, STROKE, width_of
from perception import Scene
from perception.charuco import pose_error
from twin.errors import TwinError
from twin.grasp_physics import FINGER_GEOMS
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS
from twin.world import World

from .approach import ApproachContact, ApproachTick, plan_approach, stream_approach
from .config import ServoConfig
from .grasp import (
    CLOSE_SECONDS,
    GRASP_EFFORT,
    HOLD_SECONDS,
    LIFT,
    PRESHAPE_SECONDS,
    GraspPlan,
    GraspVerdict,
    Prediction,
    paced,
    plan_grasp,
)
from .run_folder import PhaseRow
from .servo import Interrupted, ServoLoop, ServoResult, ServoStatus, hold_after_interrupt
from .tick import Tick


class PickStatus(StrEnum):
    """How a pick ended: what decisions read (the reason only describes it)."""

    grasped = "grasped"
    hand_occupied = "hand-occupied"
    approach_blocked = "approach-blocked"  # no path: nothing touched
    approach_contact = "approach-contact"  # the twin saw the arm touching on the approach
    servo_stopped = "servo-stopped"
    grasp_blocked = "grasp-blocked"
    contact = "contact"
    slipped = "slipped"
    missed = "missed"  # the fingers closed to their stop: nothing between them
    mismatch = "grasp-mismatch"  # the fingers stopped far from the twin's width: let go
    arm_fault = "arm-fault"
    driver_lost = "driver-lost"
    driver_error = "driver-error"  # the driver refused a command: it is there, and said why
    interrupted = "interrupted"


class PickResult(NamedTuple):
    """How a pick ended."""

    status: PickStatus
    reason: str
    servo: ServoResult | None
    verdict: GraspVerdict | None
    phases: list[tuple[str, Tick | PhaseRow]]
    robot_seconds: float  # commanded motion time, all phases
    wall_seconds: float  # from the pick's start to its end: motion, compute and planning


def _follow(world: World, driver: Driver, q: np.ndarray) -> None:
    """The twin's arm and fingers at their measured state."""
    world.set_arm(q)
    if (fingers := driver.read_hand()) is not None:
        world.set_fingers(fingers)


class _Stopped(Exception):
    """A measured state the twin sees touching something it must not."""


class _ArmFault(Exception):
    """The arm is not where the pick told it to be, or the driver dropped its commands."""


#: How far the measured joints may be from the phase's last commanded step at its end [rad].
#: The arm is then somewhere on its last step (it was given one period for it, and a converged
#: servo sends its last one without waiting); measured against that step, the mock's tracking
#: lag over the bus leaves at most 0.6 mrad at a pick's phase ends. 0.003 rad (about 1 mm at the
#: hand) leaves room for a real arm's servo error while a step the arm never made is caught.
ARM_TOLERANCE = 0.003


def step_error(q: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Per joint, how far ``q`` is from the nearest point of the step ``start`` to ``end``."""
    alphas = np.linspace(0.0, 1.0, 21)[:, None]
    along = start + alphas * (end - start)
    best = int(np.abs(along - q).max(axis=1).argmin())
    return np.abs(along[best] - q)


def check_arm(
    driver: Driver,
    phase: str,
    step: tuple[np.ndarray, np.ndarray] | None,
    before: dict[str, int],
    width: float | None = None,
) -> None:
    """Stop unless the arm measures a point of its last ``step`` and no new command was dropped.

    With ``width`` [m], the fingers too must measure it (where the driver reports them): a
    hand that did not open would come down on the target.

    Raises:
        _ArmFault: naming the joint and its error, the fingers' width, or the dropped commands.
    """
    faults = driver.command_faults()
    new = {k: n - before.get(k, 0) for k, n in faults.items() if n > before.get(k, 0)}
    if new:
        dropped = ", ".join(f"{n} {k}" for k, n in sorted(new.items()))
        raise _ArmFault(f"{phase}: the driver dropped commands of this pick ({dropped})")
    if width is not None and (gap := _pad_gap(driver)) is not None and not at_width(driver, width):
        raise _ArmFault(
            f"{phase}: the fingers measure {gap * 1000:.1f} mm, not the {width * 1000:.0f} mm "
            "commanded: the hand did not follow"
        )
    if step is None:
        return
    error = step_error(driver.read_state(), *step)
    if error.max() > ARM_TOLERANCE:
        j = int(error.argmax())
        raise _ArmFault(
            f"{phase}: the arm is {error[j]:.4f} rad from its commanded path on "
            f"{ARM_JOINTS[j]} (tolerance {ARM_TOLERANCE} rad): it did not follow the commands"
        )


def _unexpected_contact(world: World) -> str:
    """The first contact of the robot other than the fingers on the target, or ""."""
    target = world.scene.target.id
    for robot, other, depth in world.robot_contacts():
        if not (other == target and robot in FINGER_GEOMS):
            return f"{robot} touches {other} ({depth * 1000:.1f} mm deep)"
    return ""


#: Fingers this near a stop [m] rest there: nothing between them (hand.py's stroke).
AT_STOP = 0.003


def _pad_gap(driver: Driver) -> float | None:
    """The pad gap the fingers measure [m], or None when the driver reports no finger joints."""
    fingers = driver.read_hand()
    return None if fingers is None else width_of(float(fingers[0]))


def held_width(driver: Driver) -> float | None:
    """The pad gap [m] when the fingers rest between their stops, else None.

    Fingers that stopped short of both stops are closed on something (or were left at a
    pre-grasp width): opening them would drop what they hold. None too when the driver
    reports no finger joints, since then nothing is known.
    """
    width = _pad_gap(driver)
    if width is None:
        return None
    return width if STROKE[0] + AT_STOP < width < STROKE[1] - AT_STOP else None


def at_width(driver: Driver, width: float) -> bool:
    """Whether the fingers measure ``width`` [m] (the open stop, for a width beyond it).

    False when the driver reports no finger joints: then the hand is given its time.
    """
    gap = _pad_gap(driver)
    return gap is not None and abs(gap - min(width, STROKE[1])) <= AT_STOP


#: The fingers of a pinch stop within this of the twin's width across the target [m]: in the
#: simulated cell they stop 0-3.5 mm from perception's width (the pads sink in, sizes are a
#: few mm off). Farther off they stopped on something else: on a box's top edge (56.6 mm on
#: a 40 mm box 60 mm tall squeezed upwards), on a chord of a can off its centre (36.3 mm on
#: a 44 mm one, which then fell on the way), or on a neighbour.
WIDTH_MISMATCH = 0.006

#: A held object's gap may narrow this much from the close to the end of the hold [m]: in the
#: simulated cell a 40 mm, 0.5 kg box lifted 50 mm narrows by 3.5 mm as the pads sink into
#: it, and a can that turns in the pinch as it rises by 6.4 mm (held: it rose 73 mm); one at
#: friction 0.05 slides out and the fingers close to their stop, 30 mm narrower.
SLIP_GAP = 0.010


def felt(driver: Driver) -> tuple[str, float | None]:
    """What the fingers say after the close: ``sensed``, ``missed`` or ``unsensed``, and the gap.

    A mock's fingers hold nothing (they close to their stop through any object), and a driver
    that reports no finger joints says nothing: both are ``unsensed``. Otherwise a gap at the
    closed stop is a miss, and any other is an object between the pads.
    """
    gap = _pad_gap(driver)
    if gap is None or driver.kind == "mock":
        return "unsensed", gap
    return ("missed" if gap <= STROKE[0] + AT_STOP else "sensed"), gap


#: The grasp planned at the goal is the one the pick goes down when the servo ends this near
#: the goal (it converges within a millimetre): the first step of the descent joins
#: the planned line, which is the line the prediction ran. Farther off, it plans anew there.
AGREE = (2.0, 1.0)  # [mm, deg]


def plan_at_goal(
    scene: Scene,
    qpos: np.ndarray,
    kin: ArmKinematics,
    goal: np.ndarray,
    q_start: np.ndarray,
    effort: float,
    truth: Scene | None,
) -> tuple[GraspPlan, Prediction] | None:
    """The grasp planned and its descent predicted from the goal pose, in twins of its own.

    Run while the servo runs (a thread of its own, a copy of the kinematics, a twin of its own),
    so that where the servo converges the arm need not wait for it. None when the goal is out
    of reach or the grasp blocked there: the pick then plans from where the servo ended and
    says why. ``qpos`` is the twin's whole robot (its other joints as the robot has them).
    """
    kin = copy.deepcopy(kin)
    try:
        q_goal = solve_ik(kin, goal, seeds=[q_start]).q
        twin = World(scene)
        twin.set_joint_state(dict(zip(twin.joint_names, qpos, strict=True)))
        plan = plan_grasp(twin, kin, q_goal, effort)
        return plan, Prediction(truth or scene, plan)
    except TwinError:
        return None


def agrees(kin: ArmKinematics, q_planned: np.ndarray, q_end: np.ndarray) -> bool:
    """Whether the camera at ``q_end`` is within AGREE of where the plan starts."""
    mm, deg = pose_error(kin.pose(q_planned), kin.pose(q_end))
    return mm <= AGREE[0] and deg <= AGREE[1]


def _hold_steps(seconds: float, period: float) -> int:
    return max(1, math.ceil(seconds / period - 1e-9))


def run_pick(
    world: World,
    kin: ArmKinematics,
    loop: ServoLoop,
    q_start: np.ndarray,
    driver: Driver,
    config: ServoConfig,
    effort: float = GRASP_EFFORT,
    truth: Scene | None = None,
    say: Callable[[str], None] = lambda _: None,
    on_tick: Callable[[Tick], None] | None = None,
    open_hand: bool = False,
    on_lift: Callable[[np.ndarray], None] | None = None,
) -> PickResult:
    """Pick the scene's target with ``driver``, from wherever the arm is now.

    The hand opens first. Fingers resting between their stops may hold something (the last
    pick's object, 50 mm up), which would fall: then nothing is sent and the pick ends
    ``hand-occupied``, unless ``open_hand``. Before the final approach the arm waits
    PRESHAPE_SECONDS for the fingers to reach the grasp's pre-grasp width, unless they measure
    it already (open since the start, the usual grasp: 0.4 s less per pick).

    Args:
        world: the twin (its target is the object to pick).
        kin: the camera's kinematics.
        loop: the servo loop, built for the goal seen from ``q_start``.
        q_start: the servo's start [rad] (inside the networks' range).
        driver: a connected driver (in process, or over the bus).
        config: the servo's configuration (its period paces every phase).
        effort: the hand's effort when it closes [%].
        truth: the scene the physics check runs in (default: the twin's own); the error study
            passes a scene perturbed like perception's errors.
        say: receives one line per phase.
        on_tick: receives each servo iteration.
        open_hand: open the hand even when it may hold something.
        on_lift: called with the joints the lift ends at [rad] as the lift starts (the next
            phase plans from there while the arm lifts and holds).

    Raises:
        Interrupted: Ctrl-C, with the pick so far (status "interrupted"); the arm was told to
            hold.
    """
    phases: list[tuple[str, Tick | PhaseRow]] = []  # one per commanded servo period
    period = config.period
    phase, servo, verdict = "approach", None, None
    started = time.monotonic()

    def ended(status: PickStatus, reason: str) -> PickResult:  # the pick as far as it came
        robot = len(phases) * period
        return PickResult(status, reason, servo, verdict, phases, robot, time.monotonic() - started)

    def approached(t: ApproachTick) -> None:
        k = len(phases)  # the approach is the first phase
        phases.append(("approach", PhaseRow(k, t.q, t.command, t.sequence, HAND_OPEN * 1000)))
        world.set_arm(np.array(t.q))
        loop.telemetry.phase_step(len(phases), world, "approach")

    def stream(
        name: str, targets: list[np.ndarray], hand_mm: float, fingers_there: bool = False
    ) -> None:
        nonlocal phase
        phase = name
        targets = paced(driver.read_state(), targets, max_step)
        for k, target in enumerate(targets):
            q = driver.read_state()
            _follow(world, driver, q)
            if hit := _unexpected_contact(world):
                raise _Stopped(f"{name}: {hit}")
            loop.telemetry.phase_step(len(phases), world, name)
            sent = driver.send_command(ARM_JOINTS, target, period)
            phases.append((name, PhaseRow(k, tuple(q), sent.position, sent.sequence, hand_mm)))
            driver.advance(period)
        width = hand_mm / 1000 if fingers_there else None
        check_arm(driver, name, last_step(name), faults, width)

    def last_step(name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """A phase's last commanded step: from where the arm measured to its target."""
        rows = [row for n, row in phases if n == name]
        return (np.asarray(rows[-1].q), np.asarray(rows[-1].command)) if rows else None

    max_step = kin.velocity * config.velocity_scale * period  # what a joint moves in a period
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="grasp-physics")
    try:
        if not open_hand and (held := held_width(driver)) is not None:
            return ended(
                PickStatus.hand_occupied,
                f"the fingers rest at {held * 1000:.0f} mm, short of both stops: the hand may "
                "hold something, which opening it would drop; take it out of the hand, or "
                "pass --open-hand",
            )
        qpos = world.data.qpos.copy()
        ahead = pool.submit(
            plan_at_goal, world.scene, qpos, kin, loop.goal_pose, q_start, effort, truth
        )
        faults = driver.command_faults()
        q_now = driver.read_state()
        driver.send_hand(HAND_OPEN, 100.0)
        try:
            with driver.keep_alive(period):
                path = plan_approach(world, kin, q_now, q_start)
            ticks = stream_approach(driver, world, kin, path, config, on_step=approached)
        except ApproachContact as err:
            return ended(PickStatus.approach_contact, str(err))
        except TwinError as err:
            return ended(PickStatus.approach_blocked, str(err))
        check_arm(driver, "approach", last_step("approach"), faults)
        say(
            f"approach: {len(path) - 1} segment(s), {len(ticks)} steps, {len(ticks) * period:.2f} s"
        )
        phase = "servo"
        servo = loop.run(driver, on_tick=on_tick)
        phases += [("servo", t) for t in servo.ticks]
        say(f"servo: {servo.status}, {servo.reason}")
        if servo.status != ServoStatus.converged:
            return ended(PickStatus.servo_stopped, servo.reason)
        check_arm(driver, "servo", last_step("servo"), faults)
        phase, q_end = "grasp check in the twin", driver.read_state()
        try:
            with driver.keep_alive(period):
                planned = ahead.result()  # planned at the goal while the servo ran
                if planned is not None and agrees(kin, planned[0].descend[0], q_end):
                    plan, prediction = planned
                    plan = plan._replace(descend=[q_end, *plan.descend[1:]])
                else:  # the servo ended elsewhere: planned from where it is
                    plan = plan_grasp(world, kin, q_end, effort)
                    prediction = Prediction(truth or world.scene, plan)
        except TwinError as err:
            return ended(PickStatus.grasp_blocked, str(err))
        if (verdict := prediction.collision()) is not None:  # never command what it sees hit
            return ended(PickStatus.grasp_blocked, verdict.reason)
        say("twin physics: the descent touches nothing but the target")
        rest = pool.submit(prediction.close_and_lift)  # while the arm goes down
        driver.send_hand(plan.open_width, 100.0)
        hand_mm = plan.open_width * 1000
        if at_width(driver, plan.open_width):  # open since the start: nothing to wait for
            say("preshape: none, the fingers are at the pre-grasp width already")
        else:
            stream("preshape", [q_end] * _hold_steps(PRESHAPE_SECONDS, period), hand_mm, True)
            say(f"preshape: hand to {hand_mm:.0f} mm")
        stream("descend", plan.descend[1:], hand_mm, fingers_there=True)
        say(f"descend: {plan.depth * 1000:.1f} mm in {len(plan.descend) - 1} steps")
        with driver.keep_alive(period):
            verdict = rest.result()
        say(f"twin physics predicts: {verdict.reason}")
        if verdict.collisions:
            driver.hold()
            return ended(
                PickStatus.grasp_blocked,
                f"{verdict.reason} in the close or the lift; the arm is held at the bottom of "
                "the descent, the hand open",
            )
        driver.send_hand(plan.close_width, plan.effort)
        hand_mm = plan.close_width * 1000
        stream("close", [plan.descend[-1]] * _hold_steps(CLOSE_SECONDS, period), hand_mm)
        say(f"close: width {hand_mm:.0f} mm at {plan.effort:.0f} % effort")
        across = float(min(world.scene.target.extents[:2]))
        sense, closed = felt(driver)
        if sense == "missed":
            driver.hold()
            return ended(
                PickStatus.missed,
                f"the fingers closed to {closed * 1000:.1f} mm, their stop, where the "
                f"twin expected the target {across * 1000:.1f} mm across; the arm is held",
            )
        if sense == "sensed" and abs(closed - across) > WIDTH_MISMATCH:
            driver.send_hand(plan.open_width, 100.0)
            stream("let go", [plan.descend[-1]] * _hold_steps(PRESHAPE_SECONDS, period), hand_mm)
            driver.hold()
            return ended(
                PickStatus.mismatch,
                f"the fingers stopped at {closed * 1000:.1f} mm where the twin has the target "
                f"{across * 1000:.1f} mm across: they hold something else (an edge, another "
                "object); the hand opened again at the bottom of the descent, the arm is held",
            )
        say(f"fingers: {sense}" + (f" at {closed * 1000:.1f} mm" if closed is not None else ""))
        if on_lift is not None:
            on_lift(plan.lift[-1])
        stream("lift", plan.lift[1:], hand_mm)
        say(f"lift: {LIFT * 1000:.0f} mm in {len(plan.lift) - 1} steps")
        stream("hold", [plan.lift[-1]] * _hold_steps(HOLD_SECONDS, period), hand_mm)
        say(f"hold: {HOLD_SECONDS:.1f} s")
        if sense == "sensed" and (now := _pad_gap(driver)) is not None and closed - now > SLIP_GAP:
            driver.hold()
            return ended(
                PickStatus.slipped,
                f"the fingers closed from {closed * 1000:.1f} to {now * 1000:.1f} mm "
                "during the lift and hold; the arm is held",
            )
    except _Stopped as err:
        return ended(PickStatus.contact, str(err))
    except _ArmFault as err:
        return ended(PickStatus.arm_fault, str(err))
    except DriverLost as err:
        return ended(PickStatus.driver_lost, str(err))
    except DriverError as err:  # a refused command: the driver is there and said why
        return ended(PickStatus.driver_error, str(err))
    except Interrupted as stop:  # in the servo, which told the arm to hold
        servo = stop.result
        phases += [("servo", t) for t in servo.ticks]
        raise Interrupted(ended(PickStatus.interrupted, servo.reason)) from stop
    except KeyboardInterrupt as err:
        reason = f"stopped by the user during the {phase}; {hold_after_interrupt(driver)}"
        raise Interrupted(ended(PickStatus.interrupted, reason)) from err
    finally:
        pool.shutdown(wait=True)
    status = PickStatus.grasped if verdict.grasped else PickStatus.slipped
    told = (
        "unsensed: this hand cannot feel the object"
        if sense == "unsensed"
        else f"the fingers hold it at {closed * 1000:.1f} mm (the twin: {across * 1000:.1f} mm)"
    )
    return ended(status, f"{verdict.reason}; {told}")
