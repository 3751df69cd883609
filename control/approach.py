"""The approach: from where the arm is (HIRO's home pose) to the servo's start above the target.

The networks were trained on starts in the paper's Range 1 (150 mm above the target, ±100 mm),
so a pick from the home pose first moves there (over a tall target, Range 1 rises with the
goal). The path is the straight line in joint space when the twin finds it collision-free;
otherwise OMPL's RRTConnect plans one around the table and the obstacles, then shortens it.
Both are sought first in the twin padded by CLEARANCE, so the path keeps clear of objects
the arm, following it a few millimetres off, would otherwise graze. Either way it is
streamed through the servo's own QP filter (joint limits with their margin, the per-step
velocity bound) and the driver's safety clamp, one step per servo period, checking the twin
for contact at every measured state.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from drivers.base import Driver
from twin.errors import TwinError
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS
from twin.world import World

from .config import ServoConfig
from .qp import JointLimits, QPFilter, StepLimit, build_filter_qp

#: Largest joint change between two collision checks along a path [rad]: about 1 mm at the hand.
CHECK_STEP = 0.002
#: Planning time allowed to RRTConnect [s].
PLAN_SECONDS = 5.0
#: Arrived when every joint is this close to the start [rad].
ARRIVED = 1e-3
#: Clearance a planned path keeps from every object where it can [m]: the arm follows the
#: path through the QP and its own tracking, a few millimetres off it at the wrist.
CLEARANCE = 0.01


class ApproachError(TwinError):
    """No collision-free approach, or contact while moving."""


class ApproachContact(ApproachError):
    """The twin sees the arm touching something: at its start, its goal, or a measured state."""


def _segment_free(world: World, a: np.ndarray, b: np.ndarray) -> bool:
    n = max(1, int(np.ceil(np.abs(b - a).max() / CHECK_STEP)))
    for k in range(n + 1):
        world.set_arm(a + (b - a) * k / n)
        if world.robot_contacts():
            return False
    return True


@functools.cache
def _seed_once(seed: int) -> None:
    """Seed OMPL's generator: possible once per process, before its first draw."""
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    ou.RNG.setSeed(seed + 1)  # OMPL refuses a seed of 0


def _rrt(world: World, kin: ArmKinematics, a: np.ndarray, b: np.ndarray, seed: int) -> list:
    from ompl import base as ob
    from ompl import geometric as og

    _seed_once(seed)
    space = ob.RealVectorStateSpace(len(a))
    bounds = ob.RealVectorBounds(len(a))
    for i, (lo, hi) in enumerate(zip(kin.lower, kin.upper, strict=True)):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)

    def valid(s) -> bool:
        world.set_arm(np.array([s[i] for i in range(len(a))]))
        return not world.robot_contacts()

    setup.setStateValidityChecker(valid)
    setup.getSpaceInformation().setStateValidityCheckingResolution(0.0005)  # of the extent
    start, goal = space.allocState(), space.allocState()
    for i in range(len(a)):
        start[i], goal[i] = float(a[i]), float(b[i])
    setup.setStartAndGoalStates(start, goal)
    setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
    if not setup.solve(PLAN_SECONDS) or not setup.haveExactSolutionPath():
        return []
    setup.simplifySolution()
    return [np.array([s[i] for i in range(len(a))]) for s in setup.getSolutionPath().getStates()]


def _path(
    world: World, kin: ArmKinematics, a: np.ndarray, b: np.ndarray, seed: int
) -> tuple[list, bool]:
    """The straight line where it is free, else RRTConnect's path (empty: none found).

    The flag says whether every segment was checked already (the line is; RRTConnect's
    states are, at its own resolution, but not its segments at CHECK_STEP).
    """
    if _segment_free(world, a, b):
        return [a, b], True
    return _rrt(world, kin, a, b, seed), False


def _touching(world: World, q: np.ndarray) -> list[tuple[str, str, float]]:
    """What the arm at ``q`` touches in the twin (as it is padded)."""
    world.set_arm(q)
    return world.robot_contacts()


def plan_approach(
    world: World,
    kin: ArmKinematics,
    q_from: np.ndarray,
    q_to: np.ndarray,
    seed: int = 0,
    to: str = "the servo's start",
) -> list[np.ndarray]:
    """Joint waypoints from ``q_from`` to ``q_to``, every segment collision-free in the twin.

    The path keeps CLEARANCE from every object where one does (the straight line, else
    RRTConnect's); otherwise it may pass closer.

    Raises:
        ApproachContact: the start or the end touches something.
        ApproachError: no path was found.
    """
    home = world.arm_q
    try:
        a, b = np.asarray(q_from, float), np.asarray(q_to, float)
        for name, q in (("the arm's pose", a), (to, b)):
            if hit := _touching(world, q):
                robot, other, d = hit[0]
                raise ApproachContact(f"{name} touches: {robot} on {other} ({d * 1000:.1f} mm)")
        with world.padded(CLEARANCE):  # a start or end within it: planned without
            ends_clear = not any(_touching(world, q) for q in (a, b))
            path, checked = _path(world, kin, a, b, seed) if ends_clear else ([], False)
        if not path:
            path, checked = _path(world, kin, a, b, seed)
        segments = itertools.pairwise(path)  # free in the padded twin: free in the twin
        if not path or not (checked or all(_segment_free(world, p, q) for p, q in segments)):
            raise ApproachError(f"no collision-free path to {to} found in {PLAN_SECONDS:.0f} s")
        return path
    finally:
        world.set_arm(home)


class ApproachTick(NamedTuple):
    """One streamed step of the approach."""

    q: tuple[float, ...]  # measured [rad]
    command: tuple[float, ...]  # the target sent [rad]
    sequence: int  # its number


def stream_approach(
    driver: Driver,
    world: World,
    kin: ArmKinematics,
    path: list[np.ndarray],
    config: ServoConfig,
    max_steps: int = 400,
    on_step: Callable[[ApproachTick], None] | None = None,
) -> list[ApproachTick]:
    """Follow ``path`` on ``driver``, one QP-filtered step per ``config.period``.

    ``on_step`` receives each step as soon as it is commanded, so that a pick stopped during
    the approach still has the steps the arm took.

    Raises:
        ApproachContact: the twin sees a contact at a measured state.
        ApproachError: the QP has no step, or the steps run out.
        DriverLost: the driver stopped answering.
    """
    limits = JointLimits(kin.lower, kin.upper, config.joint_margin)
    step = StepLimit(kin.velocity, config.period, config.velocity_scale)
    qp, eye = QPFilter(), np.eye(len(ARM_JOINTS))
    ticks: list[ApproachTick] = []
    index = 1
    for _ in range(max_steps):
        q = driver.read_state()
        world.set_arm(q)
        if hit := world.robot_contacts():
            robot, other, d = hit[0]
            raise ApproachContact(f"approach: {robot} touches {other} ({d * 1000:.1f} mm deep)")
        while index < len(path) - 1 and np.abs(path[index] - q).max() < step.max_step.min():
            index += 1
        if index == len(path) - 1 and np.abs(path[-1] - q).max() < ARRIVED:
            return ticks
        want = path[index] - q  # shrunk as a whole, so the step stays on the checked segment
        want = want / max(1.0, float(np.max(np.abs(want) / step.max_step)))
        res = qp.solve(build_filter_qp(want, eye, limits.bounds(q), step.bounds(), None))
        if not res.ok:
            raise ApproachError(f"approach: {res.reason}")
        sent = driver.send_command(ARM_JOINTS, q + res.dq, config.period)
        ticks.append(ApproachTick(tuple(q), sent.position, sent.sequence))
        if on_step is not None:
            on_step(ticks[-1])
        driver.advance(config.period)
    raise ApproachError(f"approach: not at the servo's start after {max_steps} steps")
