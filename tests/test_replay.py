"""The committed recording replays: commands reproduce the motion, states reproduce commands."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from control.config import ServoConfig
from control.embedded import embedded_mock, free_loopback_endpoint
from control.policies import OraclePolicy
from control.servo import ServoLoop
from drivers.base import Sent
from drivers.bus import BusConfig
from drivers.limits import LARM_HOME
from drivers.protocol import Attachment, decode_command, decode_state
from drivers.recording import read_recording, replay
from perception import load_scene
from twin.examples import TARGET_ONLY_SCENE
from twin.goal import goal_pose
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS
from twin.world import World

from .conftest import ROOT

RECORDING = ROOT / "fixtures" / "bus" / "mock_servo.mcap"
SCENE = TARGET_ONLY_SCENE
HOME = np.array(LARM_HOME)


def _arm(state) -> np.ndarray:
    """The arm's joints of a joint state (which also carries the hand's)."""
    index = {n: i for i, n in enumerate(state.names)}
    return state.position[[index[n] for n in ARM_JOINTS]]


def _split(path: Path):
    states, commands = [], []
    for s in read_recording(path):
        if "/joint_states/" in s.key:
            states.append(decode_state(s.payload))
        else:
            commands.append((decode_command(s.payload), Attachment.unpack(s.attachment)))
    return states, commands


def test_recording_holds_both_directions_with_attachments() -> None:
    """The fixture has states and commands, each sample with its 33-byte attachment."""
    states, commands = _split(RECORDING)
    assert len(states) > 100 and 10 < len(commands) < 60
    seqs = [a.sequence for _, a in commands]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)


def test_replayed_commands_drive_a_fresh_mock_to_the_same_final_state() -> None:
    """Over zenoh, the recorded commands bring a new mock from home to the recorded end."""
    states, commands = _split(RECORDING)
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(HOME, cfg) as server:
        n = replay(RECORDING, cfg, speed=2.0, keys="larm_controller", role="controller")
        assert n == len(commands)
        time.sleep(0.3)
        final = server.driver.read_state()
    assert server.applied == list(range(1, len(commands) + 1))  # renumbered as its own
    np.testing.assert_allclose(final, _arm(states[-1]), atol=1e-4)


class StateReplay:
    """A driver that hands the controller the recorded states its commands were computed from."""

    def __init__(self, states) -> None:
        self.states = iter(states)
        self.sent: list[np.ndarray] = []

    def read_state(self) -> np.ndarray:
        return _arm(next(self.states))

    def send_command(self, names, position, dt) -> Sent:
        self.sent.append(np.asarray(position, dtype=float))
        return Sent(len(self.sent), tuple(position), ())

    def advance(self, duration: float) -> None:
        pass


def test_replayed_states_drive_the_controller_to_the_same_commands() -> None:
    """Each command's stamp names its state; feeding those states reproduces every command."""
    states, commands = _split(RECORDING)
    by_stamp = {s.stamp_ns: s for s in states}
    used = [by_stamp[c.stamp_ns] for c, _ in commands]
    world = World(load_scene(SCENE))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    goal = goal_pose(world, kin)
    loop = ServoLoop(
        world, kin, OraclePolicy(goal.camera_pose), goal.q, goal.camera_pose, ServoConfig()
    )
    arm = StateReplay(used)
    try:
        result = loop.run(arm)
    finally:
        loop.close()
    assert result.status == "converged"
    assert len(arm.sent) == len(commands)
    # To piqp's accuracy (~1e-8 rad, bench/qp.py): a recording outlives the QP's formulation.
    for sent, (cmd, _) in zip(arm.sent, commands, strict=True):
        np.testing.assert_allclose(sent, cmd.position, rtol=0, atol=1e-7)
