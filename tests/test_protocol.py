"""The wire protocol: CDR round trips, an independent decoder, rmw_zenoh keys and attachments."""

from __future__ import annotations

import re

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic

from drivers.bus import BusConfig
from drivers.errors import MalformedMessage
from drivers.protocol import (
    JOINT_STATE,
    JOINT_TRAJECTORY,
    Attachment,
    decode_command,
    decode_state,
    encode_command,
    encode_state,
    typestore,
)

NAMES = [f"LARM_JOINT{i}" for i in range(6)]


def _independent(msgtype: str, raw: bytes):
    msgdef = typestore().generate_msgdef(msgtype, ros_version=2)[0]
    return generate_dynamic(msgtype, msgdef)[msgtype](raw)


def test_joint_state_round_trips_and_reads_independently() -> None:
    """Rosbags encodes, rosbags and mcap-ros2-support decode the same numbers."""
    q = np.linspace(-1, 1, 6)
    raw = encode_state(NAMES, q, q * 0.1, 1_700_000_000_123_456_789)
    assert raw[:4] == b"\x00\x01\x00\x00"  # little-endian CDR encapsulation, as rmw_zenoh
    back = decode_state(raw)
    assert back.names == tuple(NAMES) and back.stamp_ns == 1_700_000_000_123_456_789
    np.testing.assert_array_equal(back.position, q)
    other = _independent(JOINT_STATE, raw)
    assert list(other.name) == NAMES and list(other.position) == list(q)
    assert other.header.stamp.sec == 1_700_000_000 and other.header.stamp.nanosec == 123_456_789


def test_joint_trajectory_round_trips_and_reads_independently() -> None:
    """A one-point command keeps names, positions, time_from_start and stamp."""
    q = np.array([0.1, -0.2, -1.5, 0.3, 0.2, -0.1])
    raw = encode_command(NAMES, q, 0.08, 42)
    back = decode_command(raw)
    np.testing.assert_array_equal(back.position, q)
    assert back.time_from_start == pytest.approx(0.08) and back.stamp_ns == 42
    other = _independent(JOINT_TRAJECTORY, raw)
    assert list(other.joint_names) == NAMES and list(other.points[0].positions) == list(q)
    assert other.points[0].time_from_start.nanosec == 80_000_000


def test_keys_follow_rmw_zenoh() -> None:
    """<domain>/<ns>/<topic>/<dds type>/<RIHS01 hash>, with the documented JointState hash."""
    cfg = BusConfig(domain=3, namespace="hiro")
    assert cfg.state_key == (
        "3/hiro/joint_states/sensor_msgs::msg::dds_::JointState_/"
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    )
    assert re.fullmatch(
        r"3/hiro/larm_controller/command/trajectory_msgs::msg::dds_::JointTrajectory_/"
        r"RIHS01_[0-9a-f]{64}",
        cfg.command_key,
    )
    assert BusConfig(namespace="").state_key.startswith("0/joint_states/")


def test_attachment_is_33_bytes_and_validated() -> None:
    """Sequence, stamp and GID survive; wrong sizes are MalformedMessage."""
    att = Attachment(7, 1_700_000_000_000_000_000, bytes(range(16)))
    raw = att.pack()
    assert len(raw) == 33 and raw[16] == 16
    assert Attachment.unpack(raw) == att
    for bad in (None, raw[:32], raw + b"x", raw[:16] + b"\x08" + raw[17:]):
        with pytest.raises(MalformedMessage):
            Attachment.unpack(bad)


@pytest.mark.parametrize("raw", [b"", b"\x00\x01\x00\x00", b"\xff" * 40])
def test_garbage_is_a_malformed_message(raw: bytes) -> None:
    """Truncated or random bytes raise MalformedMessage, not an arbitrary exception."""
    with pytest.raises(MalformedMessage):
        decode_command(raw)
