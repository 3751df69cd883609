"""``drivers serve``: the robot-side process between the bus and a driver.

Each cycle (100 Hz by default: every other tick of HIRO's 200 Hz controller, ten times the
servo loop's rate) it applies the newest admitted command through the driver's safety clamp,
holds position when commands stop for longer than the watchdog (100 ms, 20 HIRO cycles) or the
controller's liveliness token disappears, and publishes the joint state. A malformed or refused
command is dropped and counted, never fatal.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import Counter

import zenoh

from .base import Driver
from .bus import BusConfig, open_session
from .errors import CommandRejected, DriverError
from .gate import CommandGate
from .protocol import Attachment, CommandMsg, decode_command, encode_state
from .safety import validate_command

log = logging.getLogger(__name__)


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
        self.stats: Counter[str] = Counter()
        self.applied: list[int] = []  # sequence numbers applied, for tests and logs
        self._lock = threading.Lock()
        self._pending: tuple[CommandMsg, Attachment] | None = None
        self._last_command = 0.0
        self._controller_alive = False
        self._held = True
        self.gid = os.urandom(16)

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

    def _on_controller(self, sample: zenoh.Sample) -> None:
        self._controller_alive = sample.kind == zenoh.SampleKind.PUT

    def apply_pending(self) -> None:
        """Send the newest admitted command to the driver through its safety clamp."""
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is None:
            return
        cmd, att = pending
        try:
            applied = self.driver.send_command(
                cmd.names, cmd.position, max(cmd.time_from_start, self.period)
            )
        except DriverError as err:
            self.stats["rejected"] += 1
            log.warning("rejected command %d: %s", att.sequence, err)
            return
        self.applied.append(att.sequence)
        self.stats["applied"] += 1
        self._held = False
        if applied.clipped:
            self.stats["clipped"] += 1
            log.warning("command %d clipped on %s", att.sequence, ", ".join(applied.clipped))

    def _watchdog(self) -> None:
        quiet = time.monotonic() - self._last_command > self.watchdog_s
        if (quiet or not self._controller_alive) and not self._held:
            self.driver.hold()
            self._held = True
            self.stats["held"] += 1
            log.warning("holding: %s", "no command" if quiet else "controller gone")

    def serve(self, stop: threading.Event, ready: threading.Event | None = None) -> None:
        """Run until ``stop`` is set."""
        cfg = self.cfg
        with open_session(cfg, listen=True) as session:
            token = session.liveliness().declare_token(cfg.alive_key("driver"))
            sub = session.declare_subscriber(cfg.command_key, self._on_command)
            watch = session.liveliness().declare_subscriber(
                cfg.alive_key("controller"), self._on_controller, history=True
            )
            pub = session.declare_publisher(
                cfg.state_key, encoding=zenoh.Encoding.APPLICATION_CDR, express=True
            )
            if ready is not None:
                ready.set()
            seq, next_tick = 0, time.monotonic()
            names = self.driver.joint_names
            previous = self.driver.read_state()
            while not stop.is_set():
                self.apply_pending()
                self._watchdog()
                self.driver.advance(self.period)
                q = self.driver.read_state()
                stamp = time.time_ns()
                payload = encode_state(names, q, (q - previous) / self.period, stamp, cfg.distro)
                pub.put(payload, attachment=Attachment(seq, stamp, self.gid).pack())
                previous, seq = q, seq + 1
                next_tick += self.period
                time.sleep(max(0.0, next_tick - time.monotonic()))
            for entity in (pub, watch, sub, token):
                entity.undeclare()
