"""The wire protocol: ROS 2 message types in CDR (rosbags) on rmw_zenoh-style keys.

Keys follow rmw_zenoh's data layout, ``<domain>/<namespace>/<topic>/<dds type>/<type hash>``
(RIHS01, or Humble's ``TypeHashNotSupported``: see :data:`DISTROS`),
and every sample carries rmw_zenoh's 33-byte attachment (int64 LE sequence number, int64 LE
source timestamp [ns since the epoch], uint8 GID length 16, 16-byte GID), so a ROS 2 node on
rmw_zenoh reads the traffic as ordinary topics.

- ``larm_controller/command``: trajectory_msgs/msg/JointTrajectory, controller to driver: one
  point (a streamed setpoint) or several (a trajectory to follow);
- ``lhand_controller/command``: control_msgs/msg/GripperCommand, controller to driver: the pad
  gap in metres (``position``, ROS's unit) and the effort in percent of the hand servos' torque
  (``max_effort``, HIRO's unit); the attachment's stamp and sequence make it stale-checkable;
- ``joint_states``: sensor_msgs/msg/JointState, driver to controller (arm and finger joints);
- ``driver/reports``: JSON, driver to controller: what the driver did with each arm command
  (:class:`CommandReport`), so the controller records what the driver applied in the driver's
  own words, not what it sent.

A command's header stamp is the stamp of the joint state it was computed from, which is what
lets a recording be replayed against the controller deterministically.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import cache
from typing import NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from .errors import MalformedMessage

JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
GRIPPER_COMMAND = "control_msgs/msg/GripperCommand"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
COMMAND_TOPIC = "larm_controller/command"
HAND_TOPIC = "lhand_controller/command"
STATE_TOPIC = "joint_states"
#: The message type of each of our topics.
TOPIC_TYPES = {
    STATE_TOPIC: JOINT_STATE,
    COMMAND_TOPIC: JOINT_TRAJECTORY,
    HAND_TOPIC: GRIPPER_COMMAND,
}
GID_LENGTH = 16
_ATTACHMENT = struct.Struct("<qqB16s")


class Distro(NamedTuple):
    """How one ROS distribution's rmw_zenoh names and stamps a topic."""

    store: Stores  # rosbags' message definitions (type hashes depend on them)
    type_hash: bool  # the RIHS01 hash in keys and tokens (Humble writes TypeHashNotSupported)
    rmw_zenoh: str  # the first rmw_zenoh_cpp release with our 33-byte attachment ("": ROS 1)


#: rmw_zenoh_cpp before these releases (humble 0.1.0-0.1.1, jazzy 0.2.0-0.2.3, rolling up to
#: 0.5.0) wrote a labelled attachment ("sequence_number", ...) that ours is not. Noetic is
#: the ROS 1 serialisation of a robot behind a bridge, not an rmw_zenoh distro.
DISTROS = {
    "noetic": Distro(Stores.ROS1_NOETIC, True, ""),
    "humble": Distro(Stores.ROS2_HUMBLE, False, "0.1.2"),
    "jazzy": Distro(Stores.ROS2_JAZZY, True, "0.2.4"),
    "kilted": Distro(Stores.ROS2_KILTED, True, "0.6.0"),
}
ROS1 = frozenset({"noetic"})
NO_TYPE_HASH = "TypeHashNotSupported"  # what rmw_zenoh's Humble puts where the hash goes


@cache
def typestore(distro: str = "jazzy"):
    """The rosbags type store of a ROS 2 distribution (type hashes depend on it).

    rosbags ships no control_msgs; GripperCommand's two fields are registered from their
    definition, which gives the same type hash as ROS's own.
    """
    store = get_typestore(distro_info(distro).store)
    store.register(get_types_from_msg("float64 position\nfloat64 max_effort", GRIPPER_COMMAND))
    return store


def distro_info(distro: str) -> Distro:
    """The table row of ``distro``; raises ValueError naming the known ones."""
    try:
        return DISTROS[distro]
    except KeyError:
        raise ValueError(f"unknown ROS distro {distro!r}; known: {', '.join(DISTROS)}") from None


def type_hash_chunk(msgtype: str, distro: str) -> str:
    """What rmw_zenoh of ``distro`` writes for the type hash in data keys and graph tokens."""
    if not distro_info(distro).type_hash:
        return NO_TYPE_HASH
    return typestore(distro).hash_rihs01(msgtype)


def dds_type(msgtype: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_``, the type name rmw_zenoh puts in keys."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_key(
    topic: str, msgtype: str, domain: int = 0, namespace: str = "", distro: str = "jazzy"
) -> str:
    """The rmw_zenoh data key of a topic."""
    parts = [
        str(domain),
        namespace.strip("/"),
        topic.strip("/"),
        dds_type(msgtype),
        type_hash_chunk(msgtype, distro),
    ]
    return "/".join(p for p in parts if p)


class Attachment(NamedTuple):
    """rmw_zenoh's per-sample attachment."""

    sequence: int
    stamp_ns: int  # source timestamp [ns since the epoch]
    gid: bytes  # 16-byte id of the publisher

    def pack(self) -> bytes:
        """The 33 bytes on the wire."""
        return _ATTACHMENT.pack(self.sequence, self.stamp_ns, GID_LENGTH, self.gid)

    @classmethod
    def unpack(cls, raw: bytes | None) -> Attachment:
        """Parse 33 bytes; raises MalformedMessage on any other shape."""
        if raw is None or len(raw) != _ATTACHMENT.size:
            size = "none" if raw is None else f"{len(raw)} bytes"
            raise MalformedMessage(f"attachment: expected {_ATTACHMENT.size} bytes, got {size}")
        seq, stamp, length, gid = _ATTACHMENT.unpack(raw)
        if length != GID_LENGTH:
            raise MalformedMessage(f"attachment: GID length {length}, expected {GID_LENGTH}")
        return cls(seq, stamp, gid)


class JointStateMsg(NamedTuple):
    """A decoded joint state."""

    names: tuple[str, ...]
    position: np.ndarray  # [rad]
    velocity: np.ndarray  # [rad/s]
    stamp_ns: int

    def split(
        self, arm: Sequence[str], hand: Sequence[str]
    ) -> tuple[np.ndarray, np.ndarray | None, dict[str, float]]:
        """The ``arm`` joints' positions in that order, the ``hand``'s, and every other joint's.

        The hand's are None when the state lacks one of them or one is not finite (a driver
        that does not know its fingers sends NaN). The arm's are returned as they are: what a
        non-finite arm position means is the caller's to say.

        Raises:
            KeyError: an ``arm`` joint the state does not carry.
        """
        index = {n: i for i, n in enumerate(self.names)}
        positions = self.position[[index[n] for n in arm]]
        fingers = None
        if all(n in index for n in hand):
            fingers = self.position[[index[n] for n in hand]]
            if not np.isfinite(fingers).all():
                fingers = None
        mine = set(arm) | set(hand)
        pairs = zip(self.names, self.position, strict=True)
        return positions, fingers, {n: float(v) for n, v in pairs if n not in mine}


class TrajectoryPoint(NamedTuple):
    """One point of a JointTrajectory."""

    position: np.ndarray  # [rad]
    time_from_start: float  # [s]


class CommandMsg(NamedTuple):
    """A decoded position command: a JointTrajectory of one or more points."""

    names: tuple[str, ...]
    points: tuple[TrajectoryPoint, ...]
    stamp_ns: int  # stamp of the state the command was computed from

    @property
    def position(self) -> np.ndarray:
        """The last point's positions [rad]: where the command ends."""
        return self.points[-1].position

    @property
    def time_from_start(self) -> float:
        """The last point's time [s]: how long the command lasts."""
        return self.points[-1].time_from_start


def _header(ts, stamp_ns: int, distro: str, frame_id: str = ""):
    t = ts.types["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    if distro in ROS1:
        return ts.types["std_msgs/msg/Header"](seq=0, stamp=t, frame_id=frame_id)
    return ts.types["std_msgs/msg/Header"](stamp=t, frame_id=frame_id)


def _serialize(msg, msgtype: str, distro: str) -> bytes:
    ts = typestore(distro)
    raw = ts.serialize_ros1(msg, msgtype) if distro in ROS1 else ts.serialize_cdr(msg, msgtype)
    return bytes(raw)


def _stamp(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def encode_state(
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float],
    stamp_ns: int,
    distro: str = "jazzy",
) -> bytes:
    """CDR bytes of a sensor_msgs/msg/JointState."""
    ts = typestore(distro)
    msg = ts.types[JOINT_STATE](
        header=_header(ts, stamp_ns, distro),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64),
    )
    return _serialize(msg, JOINT_STATE, distro)


def encode_command(
    names: Sequence[str],
    position: Sequence[float],
    time_from_start: float,
    stamp_ns: int,
    distro: str = "jazzy",
) -> bytes:
    """CDR bytes of a trajectory_msgs/msg/JointTrajectory with one point."""
    return encode_trajectory(names, [(position, time_from_start)], stamp_ns, distro)


def encode_trajectory(
    names: Sequence[str],
    points: Sequence[tuple[Sequence[float], float]],
    stamp_ns: int,
    distro: str = "jazzy",
) -> bytes:
    """CDR bytes of a trajectory_msgs/msg/JointTrajectory: (positions [rad], time [s]) points."""
    ts = typestore(distro)

    def point(position: Sequence[float], time_from_start: float):
        sec = int(time_from_start)
        return ts.types["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.asarray(position, dtype=np.float64),
            velocities=np.zeros(0),
            accelerations=np.zeros(0),
            effort=np.zeros(0),
            time_from_start=ts.types["builtin_interfaces/msg/Duration"](
                sec=sec, nanosec=int(round((time_from_start - sec) * 1e9))
            ),
        )

    msg = ts.types[JOINT_TRAJECTORY](
        header=_header(ts, stamp_ns, distro),
        joint_names=list(names),
        points=[point(p, t) for p, t in points],
    )
    return _serialize(msg, JOINT_TRAJECTORY, distro)


def encode_image(
    image: np.ndarray, encoding: str, stamp_ns: int, frame_id: str, distro: str = "jazzy"
) -> bytes:
    """CDR bytes of a sensor_msgs/msg/Image: ``rgb8`` (H, W, 3) uint8 or ``16UC1`` (H, W) uint16."""
    ts = typestore(distro)
    data = np.ascontiguousarray(image)
    msg = ts.types[IMAGE](
        header=_header(ts, stamp_ns, distro, frame_id),
        height=data.shape[0],
        width=data.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=data.shape[1] * data.dtype.itemsize * (data.shape[2] if data.ndim == 3 else 1),
        data=data.astype(data.dtype.newbyteorder("<"), copy=False).view(np.uint8).ravel(),
    )  # fmt: skip
    return _serialize(msg, IMAGE, distro)


def encode_camera_info(
    width: int, height: int, K: np.ndarray, stamp_ns: int, frame_id: str, distro: str = "jazzy"
) -> bytes:
    """CDR bytes of a sensor_msgs/msg/CameraInfo of an undistorted pinhole camera ``K``."""
    ts = typestore(distro)
    K = np.asarray(K, dtype=np.float64)
    P = np.hstack([K, np.zeros((3, 1))])
    msg = ts.types[CAMERA_INFO](
        header=_header(ts, stamp_ns, distro, frame_id),
        height=height, width=width, distortion_model="plumb_bob", d=np.zeros(5),
        k=K.ravel(), r=np.eye(3).ravel(), p=P.ravel(), binning_x=0, binning_y=0,
        roi=ts.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )  # fmt: skip
    return _serialize(msg, CAMERA_INFO, distro)


def _decode(raw: bytes, msgtype: str, distro: str):
    ts = typestore(distro)
    try:
        if distro in ROS1:
            return ts.deserialize_ros1(raw, msgtype)
        return ts.deserialize_cdr(raw, msgtype)
    except Exception as err:  # rosbags raises assorted errors on truncated or garbled bytes
        raise MalformedMessage(f"{msgtype}: cannot decode {len(raw)} bytes: {err}") from None


def decode_state(raw: bytes, distro: str = "jazzy") -> JointStateMsg:
    """Parse a JointState; raises MalformedMessage on bad bytes or mismatched lengths."""
    m = _decode(raw, JOINT_STATE, distro)
    if len(m.position) != len(m.name):
        raise MalformedMessage(f"JointState: {len(m.name)} names, {len(m.position)} positions")
    return JointStateMsg(
        tuple(m.name), np.asarray(m.position), np.asarray(m.velocity), _stamp(m.header)
    )


#: The largest command the driver decodes [bytes]: about a thousand points of seven joints.
#: Decoding a 20 MB message would hold the driver's interpreter for tens of milliseconds, long
#: enough to stall the joint-state stream.
MAX_COMMAND_BYTES = 256 * 1024


def decode_command(raw: bytes, distro: str = "jazzy") -> CommandMsg:
    """Parse a JointTrajectory of one or more points; raises MalformedMessage otherwise."""
    if len(raw) > MAX_COMMAND_BYTES:
        raise MalformedMessage(
            f"JointTrajectory: {len(raw)} bytes, more than the {MAX_COMMAND_BYTES} accepted"
        )
    m = _decode(raw, JOINT_TRAJECTORY, distro)
    if not m.points:
        raise MalformedMessage("JointTrajectory: no points")
    points = []
    for k, p in enumerate(m.points):
        if len(p.positions) != len(m.joint_names):
            raise MalformedMessage(
                f"JointTrajectory point {k}: {len(m.joint_names)} joints, "
                f"{len(p.positions)} positions"
            )
        tfs = int(p.time_from_start.sec) + int(p.time_from_start.nanosec) * 1e-9
        points.append(TrajectoryPoint(np.asarray(p.positions, dtype=float), tfs))
    return CommandMsg(tuple(m.joint_names), tuple(points), _stamp(m.header))


def encode_hand(width: float, effort: float, distro: str = "jazzy") -> bytes:
    """Bytes of a control_msgs/msg/GripperCommand: pad gap [m] and effort [%]."""
    ts = typestore(distro)
    msg = ts.types[GRIPPER_COMMAND](position=float(width), max_effort=float(effort))
    return _serialize(msg, GRIPPER_COMMAND, distro)


def decode_hand(raw: bytes, distro: str = "jazzy") -> tuple[float, float]:
    """(width [m], effort [%]) of a GripperCommand; raises MalformedMessage on bad bytes."""
    m = _decode(raw, GRIPPER_COMMAND, distro)
    return float(m.position), float(m.max_effort)


class CommandReport(BaseModel):
    """What the driver did with one arm command, from the driver (``driver/reports``).

    ``outcome`` is ``applied`` (its target taken as sent), ``clipped`` (taken, clipped to the
    driver's position limits: ``clipped`` names the joints), ``superseded`` (a newer command
    came before the driver's next cycle), ``handover`` (pending when the arm passed to another
    controller), ``aborted`` (the arm refused a setpoint on the way), or the reason it was
    dropped on arrival (``rejected``, ``malformed``, ``not-holder`` and the gate's
    ``duplicate``, ``out-of-order``, ``sequence-jump``, ``stale``, ``future``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    gid: str = Field(pattern="^[0-9a-f]{32}$", description="the command publisher's GID, hex")
    sequence: int
    outcome: str = Field(min_length=1)
    position: tuple[float, ...] = Field((), description="the target it took [rad], if any")
    clipped: tuple[str, ...] = ()


def encode_report(report: CommandReport) -> bytes:
    """A report as the driver publishes it."""
    return report.model_dump_json().encode()


def decode_report(raw: bytes) -> CommandReport:
    """Parse a report; raises MalformedMessage naming the first bad field."""
    try:
        return CommandReport.model_validate_json(raw)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "payload"
        raise MalformedMessage(f"command report: {where}: {first['msg']}") from None
