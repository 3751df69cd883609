"""The controller's side of the bus: a driver that lives in another process.

It has the same methods the servo loop uses on the in-process mock (``read_state``,
``send_command``, ``send_hand``, ``advance``), so the loop does not know which one it drives.
The driver judges a command's age by its own clock against the stamp this host's clock put on
it, so the two clocks must agree: :meth:`BusDriver.connect` measures the offset
(:mod:`drivers.clock`) and refuses a driver whose clock is for certain more than
:data:`CLOCK_TOLERANCE_S` off, and a driver whose arm another controller holds.
It holds the controller's liveliness token and its node's tokens in rmw_zenoh's graph (so
``ros2 node list`` shows it and its samples carry the GIDs ROS tools report), and raises
:class:`DriverLost` when the driver's token vanishes or its joint states stop for longer than
``timeout_s``.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import zenoh

from .base import SessionDriver
from .bus import BusConfig, open_session
from .clock import ClockOffset, offset_interval
from .errors import ArmBusy, DriverError, DriverLost, MalformedMessage
from .graph import Node
from .hand import HAND_JOINTS, HandCommand, validate_hand
from .limits import LARM_LIMITS
from .protocol import (
    COMMAND_TOPIC,
    HAND_TOPIC,
    STATE_TOPIC,
    Attachment,
    CommandReport,
    JointStateMsg,
    decode_report,
    decode_state,
    encode_command,
    encode_hand,
)

#: Largest difference between the driver's newest state stamp and this host's clock, the wire's
#: latency included [s]. The driver drops commands stamped more than 0.25 s before its own now
#: (``drivers serve``): with its clock ahead of ours it would drop every one and the arm would
#: not move; behind, it would take commands older than that.
CLOCK_TOLERANCE_S = 0.1
#: Status queries and joint states that bound the clock offset at connect.
CLOCK_SAMPLES = 20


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
        self._hand_seq = 0  # the last sent; rmw_zenoh's publishers number from 1, as we do
        self._send = threading.Lock()  # the keep-alive thread sends too
        self._last_target: tuple[tuple[str, ...], tuple[float, ...]] | None = None
        self._stamps: list[tuple[int, int]] = []  # (sent by the driver, received here) [ns]
        self.clock: ClockOffset | None = None  # measured at connect
        self.clock_ns = time.time_ns  # stamps the commands (a test steps it)
        self.zid = ""
        self._arm: np.ndarray | None = None
        self._fingers: np.ndarray | None = None
        self._body: dict[str, float] = {}
        self.kind = "unknown"
        self._used_stamp = 0
        self._dropped = ""  # why the states since the last good one were not taken
        self._reports: dict[int, CommandReport] = {}  # the driver's, of our commands, by number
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
            sent: int | None = Attachment.unpack(raw).stamp_ns
        except MalformedMessage:
            sent = None  # a publisher without rmw_zenoh's attachment: its clock is unknown
        received = time.time_ns()
        with self._cond:
            self._state, self._state_time = msg, time.monotonic()
            self._arm, self._fingers, self._body, self._dropped = arm, fingers, body, ""
            if sent is not None and len(self._stamps) < 10 * CLOCK_SAMPLES:
                self._stamps.append((sent, received))
            self._cond.notify_all()

    def _on_report(self, sample: zenoh.Sample) -> None:
        try:
            report = decode_report(sample.payload.to_bytes())
        except MalformedMessage:
            return
        if report.gid == self.gid.hex():
            with self._cond:
                self._reports[report.sequence] = report
                self._cond.notify_all()

    def reports(self, wait_s: float = 0.0) -> list[CommandReport]:
        """The driver's reports of this controller's commands, in order of their numbers.

        ``wait_s`` [s] waits for a report of the last command sent (the reports cross the bus);
        a command the driver never saw has none.
        """
        with self._cond:
            last = self.commands_sent
            self._cond.wait_for(lambda: last == 0 or last in self._reports, wait_s)
            return [self._reports[k] for k in sorted(self._reports)]

    def _on_driver(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self._driver_alive = sample.kind == zenoh.SampleKind.PUT
            self._cond.notify_all()

    def connect(self) -> None:
        """Open the session and wait for the driver's first joint state.

        Raises:
            DriverLost: no state within ``timeout_s``.
            ArmBusy: another controller holds the arm.
            DriverError: the driver's clock and this host's are too far apart.
        """
        cfg = self.cfg
        self._session = open_session(cfg, listen=False)
        s = self._session
        self.zid = str(s.info.zid())
        node = Node(s, cfg, "controller")
        self.gid = node.endpoint("MP", COMMAND_TOPIC).gid
        self.hand_gid = node.endpoint("MP", HAND_TOPIC).gid
        node.endpoint("MS", STATE_TOPIC)
        entities = [
            node,
            s.liveliness().declare_token(cfg.controller_key(self.zid)),
            s.declare_subscriber(cfg.state_key, self._on_state),
            s.declare_subscriber(cfg.report_key(), self._on_report),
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
            self._claim()
            self._check_clock()
        except DriverError:
            self.disconnect()
            raise

    def status(self) -> dict | None:
        """The driver's status for this controller, or None from a driver without one.

        Its ``clock_ns``, ``holder`` (the zenoh session holding the arm), ``holder_name``,
        ``gids`` (this controller's publishers as the driver knows them) and ``counts`` (this
        controller's commands the driver dropped, by reason): :mod:`drivers.server`.
        """
        if self._session is None:
            return None
        replies = self._session.get(
            f"{self.cfg.status_key()}?session={self.zid}", timeout=self.timeout_s
        )
        for reply in replies:
            if reply.ok is not None:
                try:
                    return json.loads(reply.ok.payload.to_bytes())
                except ValueError:
                    return None
        return None

    def _claim(self) -> None:
        """Wait until the driver has this controller as the arm's holder and knows its GIDs.

        Raises:
            ArmBusy: another controller holds the arm (it passes on only once that one's tokens
                are gone).
        """
        deadline = time.monotonic() + self.timeout_s
        while True:
            status = self.status()
            if status is None:  # a driver without the queryable: nothing to claim
                return
            if status.get("holder") == self.zid and self.gid.hex() in status.get("gids", ()):
                return
            if status.get("holder") not in (None, self.zid):
                raise ArmBusy(
                    f"the arm at {self.cfg.endpoint} is held by {status.get('holder_name')}: "
                    "one controller at a time; stop that one first"
                )
            if time.monotonic() > deadline:
                raise ArmBusy(
                    f"the driver at {self.cfg.endpoint} did not register this controller "
                    f"within {self.timeout_s:.1f} s"
                )
            time.sleep(0.01)

    def measure_clock(self) -> ClockOffset:
        """Bound the driver's clock offset from the states so far and CLOCK_SAMPLES probes."""
        probes = []
        for _ in range(CLOCK_SAMPLES):
            t0 = time.time_ns()
            status = self.status()
            t1 = time.time_ns()
            if status is None:
                break
            probes.append((t0, int(status["clock_ns"]), t1))
        with self._cond:
            if not probes:  # then at least CLOCK_SAMPLES states
                self._cond.wait_for(lambda: len(self._stamps) >= CLOCK_SAMPLES, self.timeout_s)
            states = list(self._stamps)
        try:
            return offset_interval(states, probes)
        except ValueError as err:
            raise DriverError(f"the driver at {self.cfg.endpoint}: {err}") from None

    def _check_clock(self) -> None:
        """Refuse a driver whose clock is for certain more than CLOCK_TOLERANCE_S off ours.

        The states' source times (their attachments', which the driver's clock stamps; a
        replayed recording keeps its headers and stamps the attachments anew) and the status
        queries bound the offset (:mod:`drivers.clock`); the result is kept in :attr:`clock`
        for the run folder.

        Raises:
            DriverError: the offset's whole interval beyond the tolerance, with the estimate.
        """
        self.clock = self.measure_clock()
        if self.clock.beyond(CLOCK_TOLERANCE_S):
            lag = -self.clock.estimate
            raise DriverError(
                f"the driver at {self.cfg.endpoint} has a clock {abs(lag):.2f} s "
                f"{'behind' if lag > 0 else 'ahead of'} this host's (measured offset "
                f"{self.clock.describe()}); it judges a command's age across the two clocks "
                "(0.25 s at most), so synchronise them (chrony or NTP)"
            )

    def command_faults(self) -> dict[str, int]:
        """This controller's commands the driver dropped so far, by reason (empty: none known)."""
        status = self.status()
        return {} if status is None else {k: int(v) for k, v in status["counts"].items()}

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
        with self._send:
            self._hand_seq += 1
            att = Attachment(self._hand_seq, self.clock_ns(), self.hand_gid)
            self._hand_pub.put(payload, attachment=att.pack())
        return cmd

    def _clamp_origin(self) -> np.ndarray:
        """The newest measured arm (without taking it as the state a command is computed from)."""
        with self._cond:
            assert self._arm is not None  # connect waited for a state
            return self._arm.copy()

    def _execute(self, position: tuple[float, ...], dt: float) -> int:
        """Publish the clamped target, stamped with the state it was computed from.

        The remote driver clamps it again with its own limits and reports what it took
        (:meth:`reports`); where the arm went shows in the next joint states.
        """
        payload = encode_command(self.joint_names, position, dt, self._used_stamp, self.cfg.distro)
        with self._send:
            sequence = self._number()
            self._pub.put(
                payload, attachment=Attachment(sequence, self.clock_ns(), self.gid).pack()
            )
            self._last_target = (self.joint_names, position)
            return sequence

    @contextmanager
    def keep_alive(self, period: float) -> Iterator[None]:
        """While the controller computes, repeat its last target every ``period`` [s].

        The arm stands where it was told to stand, and the driver's watchdog sees commands: a
        normal pause for planning or prediction is then no fault, and the watchdog's holds mean
        faults. Before any target was sent there is nothing to repeat (the driver holds anyway).
        """
        stop = threading.Event()

        def repeat() -> None:
            while not stop.wait(period):
                last = self._last_target
                if last is not None and self.is_connected:
                    try:
                        self.send_command(last[0], last[1], period)
                    except DriverError:
                        return

        thread = threading.Thread(target=repeat, name="keep-alive", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def hold(self) -> None:
        """Command the last measured position."""
        self.send_command(self.joint_names, self.read_state(), 0.05)

    def advance(self, duration: float) -> None:
        """Let the real arm move for ``duration`` seconds."""
        time.sleep(duration)
