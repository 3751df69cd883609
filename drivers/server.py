"""``drivers serve``: the robot-side process between the bus and a driver.

Each cycle (100 Hz by default: every other tick of HIRO's 200 Hz controller, eight times the
servo loop's rate) it moves the driver one step along the newest admitted command, each step
through the driver's safety clamp. A one-point command is a streamed setpoint: from where the
last one left the arm to its target (clipped to the limits), linearly over its
``time_from_start`` (at most :data:`drivers.safety.MAX_STEP_S`). A command of several points is
a trajectory, followed as ros2_control's joint_trajectory_controller follows one: every point is
checked first (limits, increasing times, the velocity cap between points, the first point
reachable from the arm in its time) and one bad point rejects it whole; it is interpolated
linearly at this rate and replaces whatever ran before from the cycle it is admitted.

One controller at a time: the first zenoh session that announces a controller (our
controller's liveliness token, or a ROS 2 node's publisher of the command topic in rmw_zenoh's
graph, :mod:`drivers.graph`) holds the arm; commands of any other session are dropped, and the
arm passes to the next only once every token of the holder is gone. The watchdog is a fault
detector, not a pace: it holds the arm when no command came for the last command's duration
plus ``watchdog_s`` (100 ms, 20 HIRO cycles), or when no controller is present. Each cycle it
publishes the joint state (the arm's joints and, when the driver knows them, the fingers'). Hand
commands are checked the same way and applied at once; silence does not open the hand, which
may be holding an object. A malformed or refused command is dropped and counted, never fatal.
The status queryable answers a controller with this driver's clock (for the connect's clock
check), who holds the arm, and what was dropped of that controller's commands.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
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
    CommandReport,
    decode_command,
    decode_hand,
    encode_report,
    encode_state,
)
from .safety import check_start, check_step_time, check_trajectory, validate_command
from .watchdog import hold_reason

log = logging.getLogger(__name__)


class _Segment(NamedTuple):
    """The motion one command asks for: through ``points`` [rad] at ``times`` [s] from ``t0``.

    ``times[0]`` is 0, where the arm's setpoint was when the command was admitted.
    """

    names: tuple[str, ...]
    times: np.ndarray
    points: np.ndarray  # one row per time
    t0: float  # monotonic [s]
    command: Attachment  # whose command it is, for its report

    @property
    def duration(self) -> float:
        """The last point's time [s]."""
        return float(self.times[-1])

    def at(self, t: float) -> np.ndarray:
        """The setpoint ``t`` seconds after the start, held at the last point after the end."""
        return np.array([np.interp(t, self.times, col) for col in self.points.T])


class DriverServer:
    """Bridges the bus and one driver.

    Args:
        driver: a connected driver.
        cfg: bus settings.
        rate_hz: state publication and command application rate [Hz].
        watchdog_s: hold when no command came for this long [s].
        max_age_s: commands stamped longer ago than this are stale [s].
        max_future_s: commands stamped further ahead of this clock are dropped [s].
        clock_ns: this driver's wall clock [ns since the epoch] (a test shifts it).
    """

    def __init__(
        self,
        driver: Driver,
        cfg: BusConfig,
        rate_hz: float = 100.0,
        watchdog_s: float = 0.1,
        max_age_s: float = 0.25,
        max_future_s: float = 0.1,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.driver, self.cfg = driver, cfg
        self.period = 1.0 / rate_hz
        self.watchdog_s = watchdog_s
        self.clock_ns = clock_ns
        self.gate = CommandGate(max_age_s, max_future_s)
        self.hand_gate = CommandGate(max_age_s, max_future_s)
        self.stats: Counter[str] = Counter()
        self.session_stats: defaultdict[str, Counter[str]] = defaultdict(Counter)
        self.applied: list[int] = []  # sequence numbers applied, for tests and logs
        self._lock = threading.Lock()
        self._pending: tuple[CommandMsg, Attachment] | None = None
        self._segment: _Segment | None = None
        self._setpoint: np.ndarray | None = None
        self._last_command = 0.0
        self._tokens: dict[str, str] = {}  # a present controller's token -> its session (zid)
        self._gids: dict[bytes, str] = {}  # a present publisher's GID -> its session
        self._nodes: dict[str, str] = {}  # session -> its node's name, where known
        self._present: dict[str, None] = {}  # the present sessions, in the order they came
        self.holder: str | None = None  # the session that holds the arm
        self._command = ("", "", "")  # topic, type, hash of our command subscription, once serving
        self._hand = ("", "", "")  # the same of the hand's
        self._held = True
        self._handover = False
        self.gid = b""  # the state publisher's GID, from its graph token once serving
        self._report_pub: zenoh.Publisher | None = None  # reports, once serving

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
        except DriverError as err:
            self.stats["malformed"] += 1
            log.warning("dropped a command: %s", err)
            return "malformed"
        session = self._holding(att)
        if session is None:
            return self._drop("not-holder", att, None, "from a session that does not hold the arm")
        try:
            cmd = decode_command(payload, self.cfg.distro)
        except DriverError as err:
            return self._drop("malformed", att, session, str(err))
        try:  # a bad command must not displace a good one waiting to be applied
            if len(cmd.points) == 1:
                validate_command(cmd.names, cmd.position, self.driver.limits)
                check_step_time(cmd.time_from_start)
            else:
                check_trajectory(cmd.names, cmd.points, self.driver.limits)
        except CommandRejected as err:
            return self._drop("rejected", att, session, str(err))
        with self._lock:
            why = self.gate.admit(att, self.clock_ns(), session)
            if why is not None:
                return self._drop(why, att, session, "")
            replaced, self._pending = self._pending, (cmd, att)
            self._last_command = time.monotonic()
        if replaced is not None:
            self._report(replaced[1], "superseded")
        return None

    def _drop(self, why: str, att: Attachment, session: str | None, detail: str) -> str:
        """Count and log a dropped arm command; returns ``why``."""
        self.stats[why] += 1
        if session is not None:
            self.session_stats[session][why] += 1
        log.warning("dropped command %d: %s%s", att.sequence, why, f": {detail}" if detail else "")
        self._report(att, why)
        return why

    def _report(
        self,
        att: Attachment,
        outcome: str,
        position: np.ndarray | None = None,
        clipped: Sequence[str] = (),
    ) -> None:
        """Tell the command's publisher what became of it (once serving)."""
        if self._report_pub is None:
            return
        report = CommandReport(
            gid=att.gid.hex(),
            sequence=att.sequence,
            outcome=outcome,
            position=() if position is None else tuple(float(v) for v in position),
            clipped=tuple(clipped),
        )
        self._report_pub.put(encode_report(report))

    def _holding(self, att: Attachment) -> str | None:
        """The session of the command's publisher when that session holds the arm, else None."""
        with self._lock:
            session = self._gids.get(att.gid)
            return session if session is not None and session == self.holder else None

    def _on_hand(self, sample: zenoh.Sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        self.receive_hand(sample.payload.to_bytes(), att)

    def receive_hand(self, payload: bytes, attachment: bytes | None) -> str | None:
        """Check one hand command from the wire and apply it; returns why it was dropped, or None.

        Never raises: what is dropped is counted in :attr:`stats` under ``hand-<why>``.
        """
        try:
            att = Attachment.unpack(attachment)
            session = self._holding(att)
            if session is None:
                self.stats["hand-not-holder"] += 1
                return "hand-not-holder"
            width, effort = decode_hand(payload, self.cfg.distro)
            validate_hand(width, effort)
        except DriverError as err:
            why = "hand-rejected" if isinstance(err, CommandRejected) else "hand-malformed"
            self.stats[why] += 1
            log.warning("dropped a hand command: %s", err)
            return why
        with self._lock:
            why = self.hand_gate.admit(att, self.clock_ns(), session)
            if why is None:
                try:
                    self.driver.send_hand(width, effort)
                except DriverError as err:
                    why = "rejected"
                    log.warning("hand command %d: %s", att.sequence, err)
        if why is not None:
            self.stats[f"hand-{why}"] += 1
            self.session_stats[session][f"hand-{why}"] += 1
            return f"hand-{why}"
        self.stats["hand-applied"] += 1
        return None

    def _on_presence(self, sample: zenoh.Sample) -> None:
        """A controller's token came or went: ours, or a command publisher in the ROS graph."""
        key = str(sample.key_expr)
        gid = None
        if key.startswith(ADMIN_SPACE):
            try:
                e = Entity.parse(key)
            except MalformedMessage:
                return
            if e.kind == "NN":
                with self._lock:
                    if sample.kind == zenoh.SampleKind.PUT:
                        self._nodes.setdefault(e.zid, e.node)
                    else:
                        self._nodes.pop(e.zid, None)
                return
            if e.kind != "MP" or (e.topic, e.dds_type, e.type_hash) not in (
                self._command,
                self._hand,
            ):
                return  # not a publisher whose commands reach our keys
            session, gid = e.zid, e.gid
        else:
            session = key.rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._tokens[key] = session
                if gid is not None:
                    self._gids[gid] = session
                self._present.setdefault(session)
            else:
                self._tokens.pop(key, None)
                if gid is not None:
                    self._gids.pop(gid, None)
                if session not in self._tokens.values():
                    self._present.pop(session, None)
            self._elect()

    def _elect(self) -> None:
        """The earliest present session holds the arm; a new holder starts from a held arm."""
        holder = next(iter(self._present), None)
        if holder == self.holder:
            return
        if self.holder is not None:
            self.gate.forget(self.holder)
            self.hand_gate.forget(self.holder)
            if self._pending is not None:
                self._report(self._pending[1], "handover")
            self._pending = None
            self._handover = holder is not None  # the arm stops before the next one takes it
        self.holder = holder
        if holder is not None:
            log.info("the arm is held by %s", self.holder_name(holder))

    def holder_name(self, session: str | None = None) -> str:
        """A controller as a person reads it: its node's name and zenoh session."""
        session = self.holder if session is None else session
        node = self._nodes.get(session or "", "")
        return f"{node or 'a controller'} (zenoh session {session})"

    @property
    def controller_present(self) -> bool:
        """Whether a controller's token (ours, or a ROS command publisher's) is alive."""
        return self.holder is not None

    def status(self, session: str | None) -> dict:
        """What the status queryable answers ``session``: clock, holder, its dropped commands.

        ``stats`` are the driver's counters of everything (applied, held by reason, dropped by
        reason), for a supervisor or a soak.
        """
        with self._lock:
            holder = self.holder
            counts = dict(self.session_stats.get(session or "", {}))
            mine = [g.hex() for g, s in self._gids.items() if s == session]
        return {
            "clock_ns": self.clock_ns(),
            "holder": holder,
            "holder_name": self.holder_name(holder) if holder else "",
            "gids": mine,
            "counts": counts,
            "stats": dict(self.stats),  # one C-level copy: safe beside the threads counting
        }

    def _on_status(self, query: zenoh.Query) -> None:
        session = str(query.parameters.get("session")) if query.parameters.get("session") else None
        query.reply(query.key_expr, json.dumps(self.status(session)))

    def apply_pending(self) -> None:
        """Start the newest admitted command from the arm's last setpoint.

        A one-point command's target is clipped to the driver's position limits here (counted
        once per command); a trajectory was checked whole on arrival and its first point is
        checked here against where the arm is. :meth:`step` then clamps every point of the way
        to the velocity caps.
        """
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is None:
            return
        cmd, att = pending
        start = self._setpoint if self._setpoint is not None else self.driver.read_state()
        if len(cmd.points) == 1:
            lower = np.array([j.lower for j in self.driver.limits])
            upper = np.array([j.upper for j in self.driver.limits])
            target = np.clip(cmd.position, lower, upper)
            clipped = [n for n, a, b in zip(cmd.names, target, cmd.position, strict=True) if a != b]
            if clipped:
                self.stats["clipped"] += 1
                log.warning("command %d clipped on %s", att.sequence, ", ".join(clipped))
            report = ("clipped" if clipped else "applied", target, clipped)
            times = np.array([0.0, max(cmd.time_from_start, self.period)])
            points = np.stack([start, target])
        else:
            first = cmd.points[0]
            try:
                check_start(first.position, first.time_from_start, start, self.driver.limits)
            except CommandRejected as err:
                self._drop("rejected", att, self.holder, str(err))
                return
            times = np.array([0.0] + [p.time_from_start for p in cmd.points])
            points = np.stack([start] + [p.position for p in cmd.points])
            report = ("applied", points[-1], [])
            if times[1] == 0.0:  # a first point at the arm's position, as MoveIt sends it
                times, points = times[1:], points[1:]
        self._segment = _Segment(cmd.names, times, points, time.monotonic(), att)
        self.applied.append(att.sequence)  # before the report: whoever reads it finds it here
        self.stats["applied"] += 1
        self._held = False
        self._report(att, *report)

    def step(self) -> None:
        """Send the driver this cycle's point of the current segment."""
        seg = self._segment
        if seg is None or self._held:
            return
        try:
            applied = self.driver.send_command(
                seg.names, seg.at(time.monotonic() - seg.t0), self.period
            )
        except DriverError as err:
            self.stats["rejected"] += 1
            log.warning("rejected a setpoint: %s", err)
            self._segment = None
            self._report(seg.command, "aborted")
            return
        self._setpoint = np.array(applied.position)

    def _watchdog(self) -> None:
        due = self._segment.duration if self._segment is not None else 0.0
        silent = time.monotonic() - self._last_command
        handover, self._handover = self._handover, False
        why = hold_reason(silent, due, self.watchdog_s, handover, self.controller_present)
        if why is not None and not self._held:
            self.driver.hold()
            self._held = True
            self._segment = self._setpoint = None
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
            hand = node.endpoint("MS", HAND_TOPIC)
            self._hand = (hand.topic, hand.dds_type, hand.type_hash)
            sub = session.declare_subscriber(cfg.command_key, self._on_command)
            hand_sub = session.declare_subscriber(cfg.hand_key, self._on_hand)
            status = session.declare_queryable(cfg.status_key(), self._on_status)
            watch = session.liveliness().declare_subscriber(
                cfg.controller_key("*"), self._on_presence, history=True
            )
            graph = session.liveliness().declare_subscriber(
                graph_key(cfg.domain), self._on_presence, history=True
            )
            pub = session.declare_publisher(
                cfg.state_key, encoding=zenoh.Encoding.APPLICATION_CDR, express=True
            )
            reports = session.declare_publisher(
                cfg.report_key(), encoding=zenoh.Encoding.APPLICATION_JSON, express=True
            )
            self._report_pub = reports
            if ready is not None:
                ready.set()
            seq, next_tick = 1, time.monotonic()  # rmw_zenoh numbers from 1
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
                stamp = self.clock_ns()
                payload = encode_state(names, q, (q - previous) / self.period, stamp, cfg.distro)
                pub.put(payload, attachment=Attachment(seq, stamp, self.gid).pack())
                previous, seq = q, seq + 1
                next_tick += self.period
                time.sleep(max(0.0, next_tick - time.monotonic()))
            for entity in (pub, graph, watch, status, hand_sub, sub):
                entity.undeclare()
            self._report_pub = None  # nothing reports once the subscriptions are gone
            for entity in (reports, node, kind, token):
                entity.undeclare()
