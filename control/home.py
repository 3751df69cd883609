"""Home: the arm back to HIRO's goInitial pose by the approach planner, clear of the twin.

After a place the hand stands open above what it set down; after a stopped pick it may be
anywhere over the table. Either way the way home is planned as the approach is (the straight
line where the twin finds it free, else RRTConnect around the objects) and streamed through
the same QP filter and safety clamp. A hand that holds the scene's target carries it home:
the twin checks the path with the object in the hand. A hand left low where the twin still
has the target, holding nothing (a miss, a let-go), first rises RETREAT straight up.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from drivers.base import Driver
from drivers.errors import DriverError, DriverLost
from drivers.limits import LARM_HOME
from twin.errors import TwinError
from twin.kinematics import ArmKinematics
from twin.world import World

from .approach import ApproachContact, plan_approach, stream_approach
from .config import ServoConfig
from .grasp import vertical_line
from .pick import _ArmFault, _follow, check_arm, held_width
from .place import PlaceError, held_in_hand

#: A hand left low where the twin has the target, holding nothing, first rises this much [m].
RETREAT = 0.08


def _among_the_target(twin: World, q: np.ndarray) -> bool:
    """Whether the arm at ``q`` touches the scene's target and nothing else in ``twin``.

    After a miss or a let-go the fingers stand where the twin still has the target: a belief
    the way home must not refuse to leave.
    """
    home = twin.arm_q
    twin.set_arm(q)
    touches = twin.robot_contacts()
    twin.set_arm(home)
    return bool(touches) and all(other == twin.scene.target.id for _, other, _ in touches)


class HomeResult(NamedTuple):
    """How the way home ended: ``home``, ``home-blocked``, ``contact`` or a driver's status."""

    status: str
    reason: str
    steps: int
    robot_seconds: float
    wall_seconds: float


def run_home(world: World, kin: ArmKinematics, driver: Driver, config: ServoConfig) -> HomeResult:
    """Bring the arm to goInitial from where it is, collision-free in ``world``."""
    started, steps = time.monotonic(), 0

    def ended(status: str, reason: str) -> HomeResult:
        return HomeResult(status, reason, steps, steps * config.period, time.monotonic() - started)

    q = driver.read_state()
    twin = world
    if held_width(driver) is not None:
        try:
            twin = World(world.scene, held=held_in_hand(world.scene, kin, q))
        except PlaceError:
            pass  # not the scene's target: what it holds is unknown to the twin
    _follow(twin, driver, q)
    home = np.array(LARM_HOME)
    faults = driver.command_faults()
    try:
        if twin.held is None and _among_the_target(twin, q):
            with twin.untouchable(twin.scene.target.id):
                up = vertical_line(kin, q, RETREAT, lambda q_k: None)
                ticks = stream_approach(driver, twin, kin, up, config)
            steps += len(ticks)
            q = driver.read_state()
        with driver.keep_alive(config.period):
            path = plan_approach(twin, kin, q, home, to="goInitial")
        ticks = stream_approach(driver, twin, kin, path, config)
        steps += len(ticks)
        if ticks:
            last = np.asarray(ticks[-1].q), np.asarray(ticks[-1].command)
            check_arm(driver, "home", last, faults)
    except ApproachContact as err:
        return ended("contact", str(err))
    except TwinError as err:
        return ended("home-blocked", str(err))
    except _ArmFault as err:
        return ended("arm-fault", str(err))
    except DriverLost as err:
        return ended("driver-lost", str(err))
    except DriverError as err:
        return ended("driver-error", str(err))
    return ended("home", f"at goInitial in {steps} steps ({len(path) - 1} segment(s))")
