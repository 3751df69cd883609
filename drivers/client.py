"""The controller's side of the bus: a driver that lives in another process.

It has the same methods the servo loop uses on the in-process mock (``read_state``,
``send_command``, ``send_hand``, ``advance``), so the loop does not know which one it drives.
The driver judges a command's age by its own clock against the stamp this host's clock put on
it, so the two clocks must agree: :meth:`BusDriver.connect` refuses a driver whose states are
stamped more than :data:`CLOCK_TOLERANCE_S` from this host's now.
It holds the controller's liveliness token and its node's tokens in rmw_zenoh's graph (so
``ros2 node list`` shows it and its samples carry the GIDs ROS tools report), and raises
:class:`DriverLost` when the driver's token vanishes or its joint states stop for longer than
``timeout_s``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import numpy as np
import zenoh

from .base import SessionDriver
from .bus import BusConfig, open_session
from .errors import DriverError, DriverLost, MalformedMessage
from .graph import Node
from .hand import HAND_JOINTS, HandCommand, validate_hand
from .limits import LARM_LIMITS
from .protocol import (
    COMMAND_TOPIC,
    HAND_TOPIC,
    STATE_TOPIC,
    Attachment,
    JointStateMsg,
    decode_state,
    encode_command,
    encode_hand,
)
from .safety import Clamped

#: Largest difference between the driver's newest state stamp and this host's clock, the wire's
#: latency included [s]. The driver drops commands stamped more than 0.25 s before its own now
#: (``drivers serve``): with its clock ahead of ours it would drop every one and the arm would
#: not move; behind, it would take commands older than that.
CLOCK_TOLERANCE_S = 0.1


class BusDriver(SessionDriver):
    """Commands a remote driver over zenoh.

    Args:
        cfg: bus settings (the endpoint the driver listens on).
        timeout_s: silence after which the driver counts as lost [s].
    """

    def __init__(self, cfg: BusConfig, timeout_s: float = 1.0) -> None:
        super().__init__(LARM_LIMITS)
        self.cfg, self.timeout_s = cfg, timeout_s
        self.gid = self.hand_gid = b""  # the publishers' GIDs, from their graph tokens
        self._state: JointStateMsg | None = None
        self._state_time = 0.0
        self._driver_alive = False
        self._seq = self._hand_seq = 0
        self._arm: np.ndarray | None = None
        self._fingers: np.ndarray | None = None
        self._body: dict[str, float] = {}
        self.kind = "unknown"
        self._used_stamp = 0
        self._dropped = ""  # why the states since the last good one were not taken
        self._sent_ns: int | None = None  # the newest state's source time (its attachment)
        self._cond = threading.Condition()

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode_state(sample.payload.to_bytes(), self.cfg.distro)
            arm, fingers, body = msg.split(self.joint_names, HAND_JOINTS)
        except (MalformedMessage, KeyError):
            return
        if not np.isfinite(arm).all():  # never a state to servo or command from
            self._dropped = f"non-finite arm positions {arm.tolist()}"
            return
        raw = sample.attachment.to_bytes() if sample.attachment is not None else None
        try:
            sent = Attachment.unpack(raw).stamp_ns
        except MalformedMessage:
            sent = None  # a publisher without rmw_zenoh's attachment: its clock is unknown
        with self._cond:
            self._state, self._state_time = msg, time.monotonic()
            self._arm, self._fingers, self._body, self._dropped = arm, fingers, body, ""
            self._sent_ns = sent
            self._cond.notify_all()

    def _on_driver(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self._driver_alive = sample.kind == zenoh.SampleKind.PUT
            self._cond.notify_all()

    def connect(self) -> None:
        """Open the session and wait for the driver's first joint state.

        Raises:
            DriverLost: no state within ``timeout_s``.
            DriverError: the driver's clock and this host's are too far apart.
        """
        cfg = self.cfg
        self._session = open_session(cfg, listen=False)
        s = self._session
        node = Node(s, cfg, "controller")
        self.gid = node.endpoint("MP", COMMAND_TOPIC).gid
        self.hand_gid = node.endpoint("MP", HAND_TOPIC).gid
        node.endpoint("MS", STATE_TOPIC)
        entities = [
            node,
            s.liveliness().declare_token(cfg.alive_key("controller")),
            s.declare_subscriber(cfg.state_key, self._on_state),
            s.liveliness().declare_subscriber(
                cfg.alive_key("driver"), self._on_driver, history=True
            ),
        ]
        self._pub = s.declare_publisher(
            cfg.command_key, encoding=zenoh.Encoding.APPLICATION_CDR, express=True
        )
        self._hand_pub = s.declare_publisher(
            cfg.hand_key, encoding=zenoh.Encoding.APPLICATION_CDR, express=True
        )
        self._entities = (*entities, self._pub, self._hand_pub)
        with self._cond:
            if not self._cond.wait_for(
                lambda: self._state is not None and self._driver_alive, self.timeout_s
            ):
                self.disconnect()
                raise DriverLost(
                    f"no joint state from a driver at {cfg.endpoint} within "
                    f"{self.timeout_s:.1f} s (is `drivers serve` running?)"
                )
        prefix = cfg.kind_key("")
        for reply in s.liveliness().get(cfg.kind_key("*"), timeout=self.timeout_s):
            if reply.ok is not None and str(reply.ok.key_expr).startswith(prefix):
                self.kind = str(reply.ok.key_expr)[len(prefix) :]
        try:
            self._check_clock()
        except DriverError:
            self.disconnect()
            raise

    def _check_clock(self) -> None:
        """Refuse a driver whose newest state was sent too far from this host's now.

        The state's source time (its attachment's, the stamp the driver's clock puts on what
        it sends, as ours does on commands), not the message's header: a replayed recording
        keeps its states' headers and stamps their attachments anew.

        Raises:
            DriverError: more than :data:`CLOCK_TOLERANCE_S` apart, saying by how much.
        """
        with self._cond:
            sent = self._sent_ns
        if sent is None:
            return
        lag = (time.time_ns() - sent) / 1e9
        if abs(lag) > CLOCK_TOLERANCE_S:
            raise DriverError(
                f"the driver at {self.cfg.endpoint} stamps its joint states {abs(lag):.2f} s "
                f"{'behind' if lag > 0 else 'ahead of'} this host's clock; it judges a "
                "command's age across the two clocks (0.25 s at most), so synchronise them "
                "(chrony or NTP)"
            )

    def read_state(self) -> np.ndarray:
        """The newest joint positions [rad].

        Raises:
            DriverLost: the driver's token is gone or its states stopped.
        """
        self.require_connected()
        with self._cond:
            silent = time.monotonic() - self._state_time
            if not self._driver_alive or silent > self.timeout_s:
                why = (
                    "its liveliness token disappeared"
                    if not self._driver_alive
                    else f"no joint state for {silent:.1f} s"
                    + (f" (the last one dropped: {self._dropped})" if self._dropped else "")
                )
                raise DriverLost(f"driver at {self.cfg.endpoint} lost: {why}")
            assert self._state is not None and self._arm is not None
            self._used_stamp = self._state.stamp_ns
            return self._arm.copy()

    def read_body(self) -> dict[str, float]:
        """The robot's other joints from the newest state (torso, head, right arm)."""
        with self._cond:
            return dict(self._body)

    def read_hand(self) -> np.ndarray | None:
        """The newest finger joints [rad], or None when the driver reports none."""
        with self._cond:
            return None if self._fingers is None else self._fingers.copy()

    def send_hand(self, width: float, effort: float) -> HandCommand:
        """Check and publish a hand command; the driver checks it again before applying it."""
        self.require_connected()
        cmd = validate_hand(width, effort)
        payload = encode_hand(cmd.width, cmd.effort, self.cfg.distro)
        stamp = time.time_ns()
        self._hand_pub.put(
            payload, attachment=Attachment(self._hand_seq, stamp, self.hand_gid).pack()
        )
        self._hand_seq += 1
        return cmd

    def send_command(self, names: Sequence[str], position: Sequence[float], dt: float) -> Clamped:
        """Publish a position target, stamped with the state it was computed from.

        The remote driver clamps it; what it applied shows in the next joint states.
        """
        self.require_connected()
        payload = encode_command(names, position, dt, self._used_stamp, self.cfg.distro)
        self._pub.put(payload, attachment=Attachment(self._seq, time.time_ns(), self.gid).pack())
        self._seq += 1
        return Clamped(tuple(float(p) for p in position), ())

    def hold(self) -> None:
        """Command the last measured position."""
        self.send_command(self.joint_names, self.read_state(), 0.05)

    def advance(self, duration: float) -> None:
        """Let the real arm move for ``duration`` seconds."""
        time.sleep(duration)
