"""The HIRO driver: the real robot's standard ROS interface, reached over zenoh.

On the robot side, hironx_ros_bridge (ROS 1, on the robot's Ubuntu PC) takes
``trajectory_msgs/JointTrajectory`` on ``/larm_controller/command`` and publishes
``sensor_msgs/JointState`` on ``/joint_states`` (all 15 body joints, hrpsys order). A zenoh–ROS
bridge on that PC (zenoh-bridge-ros1, or zenoh-bridge-ros2dds behind ros1_bridge) carries the
two topics as zenoh keys. This driver talks to that bridge: it sends the left-arm joints in
HIRO's order, in radians, with ``time_from_start`` set to the step's duration, serialised in the
ROS 1 or ROS 2 form the bridge expects, and reads the left arm's joints out of the full state.

The hand: hironx drives HIRO's fingers through hrpsys's ServoController (``setHandWidth(hand,
mm)``, ``HandOpen``, ``HandClose(effort)``), which has no ROS topic. This driver publishes each
checked hand command as a ``control_msgs/GripperCommand`` (pad gap in metres, effort in percent)
on ``/lhand_controller/command``; on the robot PC a relay node subscribes to it and calls
``setHandEffort('lhand', effort)`` then ``setHandWidth('lhand', width * 1000)`` (see
docs/deployment.md). The finger joints are read from ``/joint_states`` when the bridge
publishes them.

Keys: the topic name without its leading slash under an optional prefix, which is how
zenoh-bridge-ros2dds and the classic zenoh-bridge-ros1 name them; set ``key_prefix`` to the
bridge's namespace.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, Field

from .base import SessionDriver
from .bus import BusConfig, session_config
from .errors import DriverLost, MalformedMessage
from .hand import HAND_JOINTS, HandCommand, validate_hand
from .limits import LARM_LIMITS, JointLimit
from .protocol import decode_state, encode_command, encode_hand


class HiroConfig(BaseModel):
    """Where the robot's bridge is and how it speaks."""

    model_config = ConfigDict(extra="forbid")

    endpoint: str = Field("tcp/127.0.0.1:7448", description="the bridge's zenoh endpoint")
    distro: str = Field("noetic", description="noetic (ROS 1 bytes) or a ROS 2 distro (CDR)")
    key_prefix: str = Field("", description="the bridge's namespace, prefixed to the keys")
    command_topic: str = "/larm_controller/command"
    hand_topic: str = "/lhand_controller/command"
    state_topic: str = "/joint_states"
    state_timeout: float = Field(0.5, gt=0, description="silence that counts as lost [s]")
    connect_timeout: float = Field(
        5.0, gt=0, description="wait at connect for the robot's first joint state [s]"
    )
    lease_ms: int = Field(1000, gt=0, description="transport lease: a hung bridge is dropped [ms]")
    zenoh_config: Path | None = Field(None, description="JSON5 file merged first (auth, TLS)")
    user: str | None = Field(None, description="user/password authentication to the bridge")
    password: str | None = Field(None, description="its password")
    hold_time: float = Field(0.05, gt=0, description="time_from_start of a hold command [s]")

    def key(self, topic: str) -> str:
        """The zenoh key the bridge uses for a ROS topic."""
        return "/".join(p for p in (self.key_prefix.strip("/"), topic.strip("/")) if p)


class HiroDriver(SessionDriver):
    """Left arm of a real HIRO behind a zenoh–ROS bridge.

    Args:
        cfg: bridge settings.
        limits: the driver's own limits (the last line of defence).
    """

    kind = "hiro"

    def __init__(self, cfg: HiroConfig, limits: Sequence[JointLimit] = LARM_LIMITS) -> None:
        super().__init__(limits)
        self.cfg = cfg
        self._q: np.ndarray | None = None
        self._fingers: np.ndarray | None = None
        self._body: dict[str, float] = {}
        self._t = 0.0
        self._cond = threading.Condition()
        self.last_error: str | None = None  # why the states since the last good one were dropped

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode_state(sample.payload.to_bytes(), self.cfg.distro)
            q, fingers, body = msg.split(self.joint_names, HAND_JOINTS)
            if not np.isfinite(q).all():
                raise MalformedMessage(f"non-finite left-arm positions {q.tolist()}")
        except (MalformedMessage, KeyError) as err:
            self.last_error = f"bad joint state from the robot: {err}"
            return
        with self._cond:
            self._q, self._t, self._fingers, self._body = q, time.monotonic(), fingers, body
            self.last_error = None
            self._cond.notify_all()

    def connect(self) -> None:
        """Connect to the bridge and wait for the robot's first joint state.

        Raises:
            DriverLost: no state with all left-arm joints within ``connect_timeout`` (a link
                and its subscription take a moment to set up: longer than a gap in the states
                that counts as lost).
        """
        c = self.cfg
        link = BusConfig(  # the same client settings as the controller's link: lease, login
            endpoint=c.endpoint,
            lease_ms=c.lease_ms,
            zenoh_config=c.zenoh_config,
            user=c.user,
            password=c.password,
        )
        try:
            self._session = zenoh.open(session_config(link, listen=False))
        except zenoh.ZError as err:
            raise DriverLost(f"no robot bridge at {self.cfg.endpoint}: {err}") from None
        self._sub = self._session.declare_subscriber(
            self.cfg.key(self.cfg.state_topic), self._on_state
        )
        self._pub = self._session.declare_publisher(self.cfg.key(self.cfg.command_topic))
        self._hand_pub = self._session.declare_publisher(self.cfg.key(self.cfg.hand_topic))
        self._entities = (self._sub, self._pub, self._hand_pub)
        with self._cond:
            if not self._cond.wait_for(lambda: self._q is not None, self.cfg.connect_timeout):
                self.disconnect()
                raise DriverLost(
                    f"no joint state on {self.cfg.key(self.cfg.state_topic)} from "
                    f"{self.cfg.endpoint}" + (f" ({self.last_error})" if self.last_error else "")
                )

    def read_state(self) -> np.ndarray:
        """Measured left-arm positions [rad], HIRO order.

        Raises:
            DriverLost: the robot's states stopped.
        """
        self.require_connected()
        with self._cond:
            if time.monotonic() - self._t > self.cfg.state_timeout:
                raise DriverLost(
                    f"no joint state from the robot for {self.cfg.state_timeout} s"
                    + (f" ({self.last_error})" if self.last_error else "")
                )
            assert self._q is not None
            return self._q.copy()

    def _publish(self, position: Sequence[float], duration: float) -> None:
        payload = encode_command(
            self.joint_names, position, duration, time.time_ns(), self.cfg.distro
        )
        self._pub.put(payload)

    def _clamp_origin(self) -> np.ndarray:
        """The robot's measured arm."""
        return self.read_state()

    def _execute(self, position: tuple[float, ...], dt: float) -> int:
        """Send the clamped target as a one-point trajectory."""
        self._publish(position, dt)
        return self._number()

    def send_hand(self, width: float, effort: float) -> HandCommand:
        """Check a hand command and send it to the robot PC's hand relay."""
        self.require_connected()
        cmd = validate_hand(width, effort)
        self._hand_pub.put(encode_hand(cmd.width, cmd.effort, self.cfg.distro))
        return cmd

    def read_hand(self) -> np.ndarray | None:
        """The finger joints [rad] if the robot's joint states carry them."""
        with self._cond:
            return None if self._fingers is None else self._fingers.copy()

    def read_body(self) -> dict[str, float]:
        """The robot's other joints from its last state (CHEST_JOINT0, HEAD_*, RARM_*)."""
        with self._cond:
            return dict(self._body)

    def hold(self) -> None:
        """Command the measured position, reached within ``hold_time``."""
        self._publish(self.read_state(), self.cfg.hold_time)

    def advance(self, duration: float) -> None:
        """Real time passes by itself; the server's loop does the waiting."""
