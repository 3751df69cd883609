"""Record the bus to MCAP and replay it with the original timing.

One MCAP channel per zenoh key, with the ROS 2 message schema (ros2msg) when the key names a
known type, so rerun, Foxglove and ROS tools decode it. MCAP has no per-message metadata, so
each sample's rmw_zenoh attachment goes to a sibling channel ``<key>/@attachment``, written
just before its sample with the same log time.

Replay keeps sequence numbers and GIDs but re-stamps each attachment's source time, so the
driver's staleness check judges the replay, not the age of the recording.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import zenoh
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from .bus import BusConfig, Role, open_session
from .errors import DriverError
from .graph import Node
from .protocol import (
    COMMAND_TOPIC,
    HAND_TOPIC,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    TOPIC_TYPES,
    Attachment,
    dds_type,
    typestore,
)

ATTACHMENT_SUFFIX = "/@attachment"
KNOWN_TYPES = (JOINT_STATE, JOINT_TRAJECTORY)


class Recorder:
    """Writes every sample under the robot's keys into an MCAP file until closed.

    The file is written under a temporary name and renamed into place on close, so an
    interrupted recording never leaves a truncated file behind the final name.

    Args:
        cfg: bus settings (which keys, which endpoint to connect to).
        path: the .mcap file to write.
    """

    def __init__(self, cfg: BusConfig, path: Path) -> None:
        self.cfg, self.path = cfg, path
        self._tmp = path.with_name(f".{path.name}.partial")
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self.count = 0

    def _channel(self, key: str) -> int:
        if key in self._channels:
            return self._channels[key]
        schema_id, encoding = 0, "zenoh/raw"
        for msgtype in KNOWN_TYPES:
            if f"/{dds_type(msgtype)}/" in key and not key.endswith(ATTACHMENT_SUFFIX):
                msgdef = typestore(self.cfg.distro).generate_msgdef(msgtype, ros_version=2)[0]
                schema_id = self._writer.register_schema(msgtype, "ros2msg", msgdef.encode())
                encoding = "cdr"
        self._channels[key] = self._writer.register_channel(key, encoding, schema_id)
        return self._channels[key]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        now = time.time_ns()
        with self._lock:
            if self._writer is None:
                return
            if sample.attachment is not None:
                self._writer.add_message(
                    channel_id=self._channel(key + ATTACHMENT_SUFFIX),
                    log_time=now,
                    publish_time=now,
                    data=sample.attachment.to_bytes(),
                    sequence=self.count,
                )
            self._writer.add_message(
                channel_id=self._channel(key),
                log_time=now,
                publish_time=now,
                data=sample.payload.to_bytes(),
                sequence=self.count,
            )
            self.count += 1

    def __enter__(self) -> Recorder:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self._tmp.open("wb")
        self._writer: Writer | None = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="twinservo")
        self._session = open_session(self.cfg, listen=False)
        self._node = Node(self._session, self.cfg, "recorder")
        for topic in TOPIC_TYPES:  # it records them all
            self._node.endpoint("MS", topic)
        self._sub = self._session.declare_subscriber(self.cfg.root_key(), self._on_sample)
        return self

    def __exit__(self, *exc: object) -> None:
        self._sub.undeclare()
        self._node.undeclare()
        self._session.close()
        with self._lock:
            assert self._writer is not None
            self._writer.finish()
            self._writer = None
        self._file.flush()
        os.fsync(self._file.fileno())  # the bytes on the disk before the name points at them
        self._file.close()
        os.replace(self._tmp, self.path)
        folder = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)  # and the rename itself
        finally:
            os.close(folder)


class Recorded(NamedTuple):
    """One recorded sample."""

    key: str
    log_time_ns: int
    payload: bytes
    attachment: bytes | None


def read_recording(path: Path) -> Iterator[Recorded]:
    """Samples in log-time order, each with its attachment.

    Raises:
        DriverError: the file is missing or not MCAP.
    """
    try:
        f = path.open("rb")
    except OSError as err:
        raise DriverError(f"{path}: cannot read: {err.strerror}") from None
    with f:
        pending: dict[str, bytes] = {}
        try:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if channel.topic.endswith(ATTACHMENT_SUFFIX):
                    pending[channel.topic.removesuffix(ATTACHMENT_SUFFIX)] = message.data
                    continue
                yield Recorded(
                    channel.topic, message.log_time, message.data, pending.pop(channel.topic, None)
                )
        except Exception as err:  # mcap raises several error types on a damaged file
            if isinstance(err, DriverError):
                raise
            raise DriverError(f"{path}: not a readable MCAP recording: {err}") from None


#: How long a replay holds its token after the last sample [s]: longer than a command's
#: duration, so a driver that interpolates it is not held short of its target.
TAIL_S = 0.5


def replay(
    path: Path,
    cfg: BusConfig,
    speed: float = 1.0,
    keys: str | None = None,
    role: Role | None = None,
    listen: bool = False,
) -> int:
    """Republish a recording with its original timing (divided by ``speed``).

    Args:
        path: the .mcap file.
        cfg: bus settings.
        speed: playback speed factor (> 0).
        keys: only keys containing this text (e.g. "larm_controller/command").
        role: liveliness token to hold while replaying (e.g. "controller" when replaying
            commands into a driver, whose watchdog needs the controller present).
        listen: stand in for the driver (listen on the endpoint) instead of connecting to it.

    Returns:
        The number of samples published.
    """
    if speed <= 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    samples = [s for s in read_recording(path) if keys is None or keys in s.key]
    with open_session(cfg, listen=listen) as session:
        zid = str(session.info.zid())
        token = None
        if role == "controller":
            token = session.liveliness().declare_token(cfg.controller_key(zid))
        elif role is not None:
            token = session.liveliness().declare_token(cfg.alive_key(role))
        node, gids = _publisher_tokens(session, cfg) if role == "controller" else (None, {})
        pubs = {
            k: session.declare_publisher(k, encoding=zenoh.Encoding.APPLICATION_CDR)
            for k in {s.key for s in samples}
        }
        time.sleep(0.2)  # let the subscribers' declarations reach us
        start, t0 = time.monotonic(), samples[0].log_time_ns if samples else 0
        numbers: dict[str, int] = {}
        for s in samples:
            due = start + (s.log_time_ns - t0) / 1e9 / speed
            time.sleep(max(0.0, due - time.monotonic()))
            att = None
            if s.attachment is not None:
                a = Attachment.unpack(s.attachment)
                if s.key in gids:  # as `ros2 bag play` does: our publisher, numbered from 1
                    numbers[s.key] = numbers.get(s.key, 0) + 1
                    a = Attachment(numbers[s.key], a.stamp_ns, gids[s.key])
                att = Attachment(a.sequence, time.time_ns(), a.gid).pack()
            pubs[s.key].put(s.payload, attachment=att)
        time.sleep(TAIL_S)  # the driver finishes the last command before the token goes
        if node is not None:
            node.undeclare()
        if token is not None:
            token.undeclare()
    return len(samples)


def _publisher_tokens(session: zenoh.Session, cfg: BusConfig) -> tuple[Node, dict[str, bytes]]:
    """A replaying controller's graph tokens: its command publishers' GIDs, by data key.

    The driver takes commands only from the publishers of the controller holding the arm, so a
    replay into a driver republishes the recorded commands as its own, as ``ros2 bag play``
    does.
    """
    node = Node(session, cfg, "replay")
    arm = node.endpoint("MP", COMMAND_TOPIC).gid
    hand = node.endpoint("MP", HAND_TOPIC).gid
    return node, {cfg.command_key: arm, cfg.hand_key: hand}
