"""The pick checks that the arm did what it said: dropped commands and unmade steps stop it."""

from __future__ import annotations

import time

import numpy as np
import pytest

from control.config import ServoConfig
from control.embedded import embedded_mock, free_loopback_endpoint
from control.pick import ARM_TOLERANCE, _ArmFault, check_arm, run_pick
from control.policies import OraclePolicy
from control.session import prepare_session
from drivers.bus import BusConfig, open_session
from drivers.client import BusDriver
from drivers.limits import LARM_HOME
from drivers.mock import MockDriver
from drivers.protocol import Attachment, encode_command
from perception import scene_from_dict
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS
from twin.world import World

from .test_grasp import BASE

CONFIG = ServoConfig.for_policy("oracle")
HOME = np.array(LARM_HOME)


def _pick_over_the_bus(disturb) -> tuple:
    """An oracle pick against an embedded mock over zenoh; ``disturb(arm, line)`` sees each line.

    Returns the pick's result and the driver's stats.
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    world = World(scene_from_dict(BASE))
    with embedded_mock(HOME, cfg) as server, BusDriver(cfg) as arm:
        kin = ArmKinematics(locked=world.data.qpos.copy())
        q0, loop = prepare_session(world, kin, OraclePolicy, CONFIG, None)
        try:
            result = run_pick(world, kin, loop, q0, arm, CONFIG, say=lambda s: disturb(arm, s))
        finally:
            loop.close()
        return result, dict(server.stats)


def test_a_normal_pick_over_the_bus_keeps_the_watchdog_quiet_while_it_computes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Planning and the grasp's prediction pause the commands: kept alive, no hold in them.

    The pauses are where the pick keeps the arm commanded (``keep_alive``): the approach's
    plan, the grasp's check (its planning made 3 s slower here, as on a slow machine: the plan
    begun at the goal while the servo ran is still going when it converges, and the arm waits
    for it well past the driver's 100 ms window) and the wait for the rest of the prediction.
    The driver holds in none of them, nor within a window after one, and drops no command. (A
    servo tick slowed past the window on a loaded machine is the watchdog doing its job, and
    not what this asks.)
    """
    from contextlib import contextmanager

    import control.pick

    planned = control.pick.plan_grasp
    monkeypatch.setattr(
        control.pick, "plan_grasp", lambda *a, **k: (time.sleep(3.0), planned(*a, **k))[1]
    )

    cfg = BusConfig(endpoint=free_loopback_endpoint())
    world = World(scene_from_dict(BASE))
    pauses: list[tuple[float, float]] = []
    holds: list[float] = []
    with embedded_mock(HOME, cfg) as server, BusDriver(cfg) as arm:
        keep_alive, hold = arm.keep_alive, server.driver.hold

        @contextmanager
        def timed(period: float):
            start = time.monotonic()
            with keep_alive(period):
                yield
            pauses.append((start, time.monotonic()))

        arm.keep_alive = timed
        server.driver.hold = lambda: (holds.append(time.monotonic()), hold())[1]
        kin = ArmKinematics(locked=world.data.qpos.copy())
        q0, loop = prepare_session(world, kin, OraclePolicy, CONFIG, None)
        try:
            result = run_pick(world, kin, loop, q0, arm, CONFIG, say=lambda s: None)
        finally:
            loop.close()
        stats = dict(server.stats)
    assert result.status == "grasped", result.reason
    assert len(pauses) >= 3 and max(end - start for start, end in pauses) > 0.3, pauses
    window = CONFIG.period + server.watchdog_s
    inside = [t for t in holds for start, end in pauses if start <= t <= end + window]
    assert inside == [], (inside, pauses)
    assert not any(k in stats for k in ("stale", "duplicate", "out-of-order", "sequence-jump"))


def test_a_forged_sequence_number_stops_the_pick_not_grasped() -> None:
    """A command forged with the controller's GID and sequence 2^62 after the servo: arm-fault."""

    def forge(arm: BusDriver, line: str) -> None:
        if line.startswith("servo:"):
            with open_session(arm.cfg, listen=False) as s:
                s.put(
                    arm.cfg.command_key,
                    encode_command(ARM_JOINTS, HOME, 0.08, 0),
                    attachment=Attachment(2**62, time.time_ns(), arm.gid).pack(),
                )
                time.sleep(0.1)

    result, stats = _pick_over_the_bus(forge)
    assert stats["sequence-jump"] == 1
    assert result.status == "arm-fault", result.reason
    assert "1 sequence-jump" in result.reason


def test_a_controller_clock_stepped_back_stops_the_pick_not_grasped() -> None:
    """This host's clock steps back 1 s before the descent: its commands are stale, arm-fault."""

    def step_back(arm: BusDriver, line: str) -> None:
        if line.startswith("twin physics predicts"):
            arm.clock_ns = lambda: time.time_ns() - 1_000_000_000

    result, stats = _pick_over_the_bus(step_back)
    assert stats.get("stale", 0) > 0, (result, stats)
    assert result.status == "arm-fault", result.reason
    assert "stale" in result.reason


def test_an_arm_that_did_not_make_its_step_is_a_fault() -> None:
    """A step sent but never made (no time passed) is caught; made, it passes."""
    with MockDriver(HOME) as arm:
        target = HOME + np.array([0.0, 0.0, 4 * ARM_TOLERANCE, 0.0, 0.0, 0.0])
        arm.send_command(ARM_JOINTS, target, 0.08)
        with pytest.raises(_ArmFault, match="0.0120 rad from its commanded path on LARM_JOINT2"):
            check_arm(arm, "lift", (target, target), {})
        check_arm(arm, "lift", (HOME, target), {})  # still at its start: on the step
        arm.advance(0.5)
        check_arm(arm, "lift", (target, target), {})


def test_a_hand_that_does_not_open_stops_the_pick_before_the_descent() -> None:
    """Fingers stuck closed (they report 0 mm whatever is asked): arm-fault, no descent."""
    from drivers.hand import validate_hand

    class StuckHand(MockDriver):
        def send_hand(self, width: float, effort: float):
            return validate_hand(width, effort)  # accepted, and the fingers never move

    world = World(scene_from_dict(BASE))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    q0, loop = prepare_session(world, kin, OraclePolicy, CONFIG, None)
    try:
        with StuckHand(HOME, hand=0.0) as arm:
            result = run_pick(world, kin, loop, q0, arm, CONFIG)
    finally:
        loop.close()
    assert result.status == "arm-fault", result.reason
    assert result.reason.startswith("preshape: the fingers measure 10.1 mm, not the")
    assert "descend" not in {phase for phase, _ in result.phases}
