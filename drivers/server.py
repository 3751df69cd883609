"""``drivers serve``: the robot-side process between the bus and a driver.

Each cycle (100 Hz by default: every other tick of HIRO's 200 Hz controller, eight times the
servo loop's rate) it moves the driver one step along the newest admitted command: from where
the last one left the arm to its target, linearly over the command's ``time_from_start``, each
step through the driver's safety clamp. The arm therefore moves smoothly whatever the
controller's timing. The watchdog is a fault detector, not a pace: it holds the arm when no
command came for the last command's duration plus ``watchdog_s`` (100 ms, 20 HIRO cycles), or
when no controller is present: neither our controller's liveliness token nor a ROS 2 node's
publisher of the command topic in rmw_zenoh's graph (:mod:`drivers.graph`). Each cycle it
publishes the joint state (the arm's joints and, when the driver knows them, the fingers').
Hand commands are checked the same way (malformed, out of range, stale, duplicate) and applied
at once; silence does not open the hand, which may be holding an object. A malformed or
refused command is dropped and counted, never fatal.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import NamedTuple

import numpy as np
import zenoh

from .base import Driver
from .bus import BusConfig, open_session
from .errors import CommandRejected, DriverError, MalformedMessage
from .gate import CommandGate
from .graph import ADMIN_SPACE, Entity, Node, graph_key
from .hand import HAND_JOINTS, validate_hand
from .protocol import (
    COMMAND_TOPIC,
    HAND_TOPIC,
    STATE_TOPIC,
    Attachment,
    CommandMsg,
    decode_command,
    decode_hand,
    encode_state,
)
from .safety import validate_command

log = logging.getLogger(__name__)


class _Segment(NamedTuple):
    """The motion one command asks for: ``start`` to ``target`` [rad] in ``duration`` [s]."""

    names: tuple[str, ...]
    start: np.ndarray
    target: np.ndarray
    t0: float  # monotonic [s]
    duration: float


class DriverServer:
    """Bridges the bus and one driver.

    Args:
        driver: a connected driver.
        cfg: bus settings.
        rate_hz: state publication and command application rate [Hz].
        watchdog_s: hold when no command came for this long [s].
        max_age_s: commands stamped longer ago than this are stale [s].
    """

    def __init__(
        self,
        driver: Driver,
        cfg: BusConfig,
        rate_hz: float = 100.0,
        watchdog_s: float = 0.1,
        max_age_s: float = 0.25,
    ) -> None:
        self.driver, self.cfg = driver, cfg
        self.period = 1.0 / rate_hz
        self.watchdog_s = watchdog_s
        self.gate = CommandGate(max_age_s)
        self.hand_gate = CommandGate(max_age_s)
        self.stats: Counter[str] = Counter()
        self.applied: list[int] = []  # sequence numbers applied, for tests and logs
        self._lock = threading.Lock()
        self._pending: tuple[CommandMsg, Attachment] | None = None
        self._segment: _Segment | None = None
        self._setpoint: np.ndarray | None = None
        self._last_command = 0.0
        self._controllers: set[str] = set()  # the tokens that count as a controller
        self._command = ("", "", "")  # topic, type, hash of our command subscription, once serving
        self._held = True
        self.gid = b""  # the state publisher's GID, from its graph token once serving

    def _on_command(self, sample: zenoh.Sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        self.receive(sample.payload.to_bytes(), att)

    def receive(self, payload: bytes, attachment: bytes | None) -> str | None:
        """Admit one command from the wire; returns why it was dropped, or None.

        Never raises: malformed, duplicate, out-of-order and stale commands are counted in
        :attr:`stats`, logged and dropped.
        """
        try:
            att = Attachment.unpack(attachment)
            cmd = decode_command(payload, self.cfg.distro)
        except DriverError as err:
            self.stats["malformed"] += 1
            log.warning("dropped a command: %s", err)
            return "malformed"
        try:  # a bad command must not displace a good one waiting to be applied
            validate_command(cmd.names, cmd.position, self.driver.limits)
        except CommandRejected as err:
            self.stats["rejected"] += 1
            log.warning("rejected command %d: %s", att.sequence, err)
            return "rejected"
        with self._lock:
            why = self.gate.admit(att, time.time_ns())
            if why is not None:
                self.stats[why] += 1
                log.warning("dropped command %d: %s", att.sequence, why)
                return why
            self._pending = (cmd, att)
            self._last_command = time.monotonic()
        return None

    def _on_hand(self, sample: zenoh.Sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        self.receive_hand(sample.payload.to_bytes(), att)

    def receive_hand(self, payload: bytes, attachment: bytes | None) -> str | None:
        """Check one hand command from the wire and apply it; returns why it was dropped, or None.

        Never raises: what is dropped is counted in :attr:`stats` under ``hand-<why>``.
        """
        try:
            att = Attachment.unpack(attachment)
            width, effort = decode_hand(payload, self.cfg.distro)
            validate_hand(width, effort)
        except DriverError as err:
            why = "hand-rejected" if isinstance(err, CommandRejected) else "hand-malformed"
            self.stats[why] += 1
            log.warning("dropped a hand command: %s", err)
            return why
        with self._lock:
            why = self.hand_gate.admit(att, time.time_ns())
            if why is None:
                try:
                    self.driver.send_hand(width, effort)
                except DriverError as err:
                    why = "rejected"
                    log.warning("hand command %d: %s", att.sequence, err)
        if why is not None:
            self.stats[f"hand-{why}"] += 1
            return f"hand-{why}"
        self.stats["hand-applied"] += 1
        return None

    def _on_presence(self, sample: zenoh.Sample) -> None:
        """A controller's token came or went: ours, or a command publisher in the ROS graph."""
        key = str(sample.key_expr)
        if key.startswith(ADMIN_SPACE):
            try:
                e = Entity.parse(key)
            except MalformedMessage:
                return
            if e.kind != "MP" or (e.topic, e.dds_type, e.type_hash) != self._command:
                return  # not a publisher whose commands reach our key
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._controllers.add(key)
            else:
                self._controllers.discard(key)

    @property
    def controller_present(self) -> bool:
        """Whether a controller's token (ours, or a ROS command publisher's) is alive."""
        return bool(self._controllers)

    def apply_pending(self) -> None:
        """Start the newest admitted command: a segment from the last setpoint to its target.

        The target is clipped to the driver's position limits here (counted once per command);
        :meth:`step` then clamps every point of the way to the velocity caps.
        """
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is None:
            return
        cmd, att = pending
        lower = np.array([j.lower for j in self.driver.limits])
        upper = np.array([j.upper for j in self.driver.limits])
        target = np.clip(cmd.position, lower, upper)
        if np.any(target != cmd.position):
            self.stats["clipped"] += 1
            clipped = [n for n, a, b in zip(cmd.names, target, cmd.position, strict=True) if a != b]
            log.warning("command %d clipped on %s", att.sequence, ", ".join(clipped))
        start = self._setpoint if self._setpoint is not None else self.driver.read_state()
        duration = max(cmd.time_from_start, self.period)
        self._segment = _Segment(cmd.names, start, target, time.monotonic(), duration)
        self.applied.append(att.sequence)
        self.stats["applied"] += 1
        self._held = False

    def step(self) -> None:
        """Send the driver this cycle's point of the current segment."""
        seg = self._segment
        if seg is None or self._held:
            return
        alpha = min(1.0, (time.monotonic() - seg.t0) / seg.duration)
        try:
            applied = self.driver.send_command(
                seg.names, seg.start + (seg.target - seg.start) * alpha, self.period
            )
        except DriverError as err:
            self.stats["rejected"] += 1
            log.warning("rejected a setpoint: %s", err)
            self._segment = None
            return
        self._setpoint = np.array(applied.position)

    def _watchdog(self) -> None:
        due = self._segment.duration if self._segment is not None else 0.0
        quiet = time.monotonic() - self._last_command > due + self.watchdog_s
        if (quiet or not self.controller_present) and not self._held:
            self.driver.hold()
            self._held = True
            self._segment = self._setpoint = None
            why = "no command" if quiet else "controller gone"
            self.stats["held"] += 1
            self.stats[f"held: {why}"] += 1
            log.warning("holding: %s", why)

    def _measure(self, with_hand: bool, body: tuple[str, ...]) -> np.ndarray:
        """Arm, then fingers (when the driver has them), then the other joints, in ``names``."""
        parts = [self.driver.read_state()]
        if with_hand:
            fingers = self.driver.read_hand()
            parts.append(fingers if fingers is not None else np.full(4, np.nan))
        if body:
            now = self.driver.read_body()
            parts.append(np.array([now.get(n, np.nan) for n in body]))
        return np.concatenate(parts)

    def serve(self, stop: threading.Event, ready: threading.Event | None = None) -> None:
        """Run until ``stop`` is set."""
        cfg = self.cfg
        with open_session(cfg, listen=True) as session:
            token = session.liveliness().declare_token(cfg.alive_key("driver"))
            kind = session.liveliness().declare_token(cfg.kind_key(self.driver.kind))
            node = Node(session, cfg, "driver")
            self.gid = node.endpoint("MP", STATE_TOPIC).gid
            command = node.endpoint("MS", COMMAND_TOPIC)
            self._command = (command.topic, command.dds_type, command.type_hash)
            node.endpoint("MS", HAND_TOPIC)
            sub = session.declare_subscriber(cfg.command_key, self._on_command)
            hand_sub = session.declare_subscriber(cfg.hand_key, self._on_hand)
            watch = session.liveliness().declare_subscriber(
                cfg.alive_key("controller"), self._on_presence, history=True
            )
            graph = session.liveliness().declare_subscriber(
                graph_key(cfg.domain), self._on_presence, history=True
            )
            pub = session.declare_publisher(
                cfg.state_key, encoding=zenoh.Encoding.APPLICATION_CDR, express=True
            )
            if ready is not None:
                ready.set()
            seq, next_tick = 0, time.monotonic()
            with_hand = self.driver.read_hand() is not None
            body = tuple(self.driver.read_body())
            names = self.driver.joint_names + (HAND_JOINTS if with_hand else ()) + body
            previous = self._measure(with_hand, body)
            while not stop.is_set():
                self.apply_pending()
                self._watchdog()
                self.step()
                self.driver.advance(self.period)
                q = self._measure(with_hand, body)
                stamp = time.time_ns()
                payload = encode_state(names, q, (q - previous) / self.period, stamp, cfg.distro)
                pub.put(payload, attachment=Attachment(seq, stamp, self.gid).pack())
                previous, seq = q, seq + 1
                next_tick += self.period
                time.sleep(max(0.0, next_tick - time.monotonic()))
            for entity in (pub, graph, watch, hand_sub, sub, node, kind, token):
                entity.undeclare()
