"""Driver and controller over real zenoh sessions on loopback: safety, watchdog, faults."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from control.embedded import embedded_mock, free_loopback_endpoint
from drivers.bus import BusConfig
from drivers.client import BusDriver
from drivers.errors import DriverLost
from drivers.limits import LARM_HOME, LARM_LIMITS
from drivers.mock import MockDriver
from drivers.protocol import Attachment, encode_command
from drivers.server import DriverServer

from .conftest import ROOT, driver_process

NAMES = tuple(j.name for j in LARM_LIMITS)
LOWER = np.array([j.lower for j in LARM_LIMITS])
UPPER = np.array([j.upper for j in LARM_LIMITS])
HOME = np.array(LARM_HOME)


def wait_for(predicate, timeout: float = 2.0) -> float:
    """Seconds until ``predicate()`` held; fails after ``timeout``."""
    start = time.monotonic()
    while not predicate():
        assert time.monotonic() - start < timeout, "timed out"
        time.sleep(0.002)
    return time.monotonic() - start


def test_out_of_order_and_duplicate_commands_are_dropped(bus) -> None:
    """After 1, 4, 2, 3 (and 4 again) the driver has applied 1 and 4 only."""
    _, server, ctl = bus
    for seq in (1, 4, 2, 3, 4):
        ctl.put(seq, HOME + 0.01 * seq)
        time.sleep(0.03)
    wait_for(lambda: server.stats["duplicate"] == 1)
    assert server.applied == [1, 4]
    assert server.stats["out-of-order"] == 2


def test_stale_command_is_dropped(bus) -> None:
    """A command stamped a second ago never reaches the arm."""
    _, server, ctl = bus
    ctl.put(1, HOME + 0.05, stamp_ns=time.time_ns() - 1_000_000_000)
    wait_for(lambda: server.stats["stale"] == 1)
    assert server.applied == []


def test_limit_and_speed_are_clamped_and_reported(bus) -> None:
    """A target beyond the limits is clipped to what the limits and caps allow, and counted."""
    _, server, ctl = bus
    ctl.put(1, UPPER + 1.0)
    wait_for(lambda: server.stats["clipped"] == 1)
    time.sleep(0.05)
    assert np.all(server.driver.read_state() <= UPPER + 1e-12)


def test_non_finite_command_is_rejected_and_the_arm_stays(bus) -> None:
    """NaN or inf anywhere: dropped, counted, arm unmoved."""
    _, server, ctl = bus
    before = server.driver.read_state()
    for seq, bad in enumerate((math.nan, math.inf, -math.inf), start=1):
        q = HOME.copy()
        q[seq] = bad
        ctl.put(seq, q)
    wait_for(lambda: server.stats["rejected"] == 3)
    time.sleep(0.05)
    np.testing.assert_allclose(server.driver.read_state(), before, atol=1e-12)


def test_watchdog_holds_100ms_after_the_last_command_was_due(bus) -> None:
    """When commands stop, the arm is held after the last one's 80 ms plus the watchdog's 100 ms.

    Within one state period, and not before.
    """
    _, server, ctl = bus
    ctl.put(1, HOME - 0.3)  # far: the arm is still moving when commands stop
    wait_for(lambda: server.applied == [1])
    sent = time.monotonic()
    wait_for(lambda: server.stats["held"] == 1)
    waited = time.monotonic() - sent
    assert 0.08 + server.watchdog_s - server.period <= waited
    assert waited <= 0.08 + server.watchdog_s + server.period + 0.02


def test_late_commands_of_a_normal_run_never_trip_the_watchdog(bus) -> None:
    """Commands every 80-150 ms (a servo step and its compute, on a busy machine): no hold.

    The arm moves by interpolated steps, never one jump per command.
    """
    _, server, ctl = bus
    rng = np.random.default_rng(0)
    q, seen = HOME.copy(), []
    for seq in range(1, 31):
        q = q - 0.004
        ctl.put(seq, q)
        end = time.monotonic() + rng.uniform(0.08, 0.15)
        while time.monotonic() < end:
            seen.append(server.driver.read_state())
            time.sleep(0.005)
    assert server.stats["held"] == 0 and server.stats["applied"] == 30
    steps = np.abs(np.diff(np.array(seen), axis=0)).max(axis=1)
    assert steps.max() < 0.004 * 0.6  # a command's 4 mrad arrive in several state steps
    wait_for(lambda: np.abs(server.driver.read_state() - q).max() < 1e-4)


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    payload=st.binary(max_size=300),
    attachment=st.one_of(st.none(), st.binary(max_size=40)),
    positions=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=8),
)
def test_fuzzed_payloads_never_crash_or_leave_the_limits(payload, attachment, positions) -> None:
    """Random bytes, random attachments and random numbers: no exception, arm inside limits."""
    arm = MockDriver(HOME)
    arm.connect()
    server = DriverServer(arm, BusConfig())
    good_att = Attachment(1, time.time_ns(), b"\x00" * 16).pack()
    server.receive(payload, attachment)
    server.receive(encode_command(NAMES[: len(positions)], positions, 0.08, 0), good_att)
    if len(positions) == 6:
        server.receive(
            encode_command(NAMES, positions, 0.08, 0),
            Attachment(2, time.time_ns(), b"\x00" * 16).pack(),
        )
    server.apply_pending()
    for _ in range(10):
        server.step()
        arm.advance(0.01)
    q = arm.read_state()
    assert np.all(q >= LOWER) and np.all(q <= UPPER)


def _spawn(code: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_killing_the_driver_stops_the_controller_within_1s() -> None:
    """Kill -9 of `drivers serve`: the controller's next read raises DriverLost within 1 s."""
    endpoint = free_loopback_endpoint()
    with (
        driver_process(endpoint) as proc,
        BusDriver(BusConfig(endpoint=endpoint), timeout_s=5.0) as client,
    ):
        client.read_state()
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        killed = time.monotonic()

        def lost() -> bool:
            try:
                client.read_state()
            except DriverLost:
                return True
            return False

        wait_for(lost, timeout=1.0)
        assert time.monotonic() - killed < 1.0


def test_killing_the_controller_makes_the_driver_hold() -> None:
    """Kill -9 of a controller streaming commands: the driver holds and the arm stops."""
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    code = f"""
import time, numpy as np
from drivers.bus import BusConfig
from drivers.client import BusDriver
with BusDriver(BusConfig(endpoint={cfg.endpoint!r})) as c:
    q = c.read_state()
    print('streaming', flush=True)
    for i in range(10000):
        c.send_command(c.joint_names, q - 0.002 * i, 0.08)
        time.sleep(0.02)
"""
    with embedded_mock(HOME, cfg) as server:
        proc = _spawn(code)
        try:
            assert "streaming" in proc.stdout.readline()
            wait_for(lambda: server.stats["applied"] > 5)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            wait_for(lambda: server.stats["held"] >= 1, timeout=1.0)
            q1 = server.driver.read_state()
            time.sleep(0.2)
            np.testing.assert_allclose(server.driver.read_state(), q1, atol=1e-6)
        finally:
            proc.kill()


def test_bus_driver_without_a_driver_says_so() -> None:
    """Connecting to an endpoint nobody serves fails within the timeout, naming it."""
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with pytest.raises(DriverLost, match=r"no driver reachable at tcp/127\.0\.0\.1"):
        BusDriver(cfg, timeout_s=0.3).connect()


def test_zenoh_defaults_are_loopback_and_a_short_lease() -> None:
    """The session config listens on loopback only, multicast off, lease 1 s."""
    from drivers.bus import session_config

    conf = session_config(BusConfig(), listen=True)
    assert conf.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("transport/link/tx/lease") == "1000"
    assert isinstance(conf, zenoh.Config)


def _state_sample(q: np.ndarray, fingers: np.ndarray, stamp_ns: int | None = None):
    """A joint-state sample as the bus delivers it (arm, then fingers)."""
    from types import SimpleNamespace

    from drivers.hand import HAND_JOINTS
    from drivers.protocol import encode_state

    names, position = list(NAMES) + list(HAND_JOINTS), np.concatenate([q, fingers])
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    raw = encode_state(names, position, np.zeros(10), 0, "jazzy")  # a header as replayed
    att = Attachment(0, stamp, bytes(16)).pack()
    return SimpleNamespace(
        payload=SimpleNamespace(to_bytes=lambda: raw),
        attachment=SimpleNamespace(to_bytes=lambda: att),
    )


def test_the_controller_never_takes_an_arm_state_that_is_not_finite() -> None:
    """A state with a NaN arm joint is dropped and named; NaN fingers (unknown) read as None."""
    sample = _state_sample

    arm = BusDriver(BusConfig())
    bad = HOME.copy()
    bad[2] = math.nan
    arm._on_state(sample(bad, np.zeros(4)))
    assert arm._arm is None and "non-finite arm positions" in arm._dropped
    arm._on_state(sample(HOME, np.full(4, math.nan)))
    np.testing.assert_array_equal(arm._arm, HOME)
    assert arm.read_hand() is None and arm._dropped == ""


@pytest.mark.parametrize("shift_s", [0.3, -0.3])
def test_a_driver_whose_clock_is_off_is_refused_with_the_measured_offset(shift_s: float) -> None:
    """A driver whose clock runs 0.3 s ahead or behind is refused, the offset measured.

    The message gives the estimate within 0.05 s of the true shift: the status probes bound it
    from both sides, whatever the delays on the way.
    """
    from drivers.errors import DriverError

    cfg = BusConfig(endpoint=free_loopback_endpoint())
    shift = int(shift_s * 1e9)
    with embedded_mock(HOME, cfg, clock_ns=lambda: time.time_ns() + shift):
        with pytest.raises(DriverError) as err:
            BusDriver(cfg).connect()
    side = "ahead of" if shift_s > 0 else "behind"
    assert f"0.30 s {side} this host's" in str(err.value)
    measured = float(str(err.value).split("measured offset ")[1].split(" s")[0])
    assert measured == pytest.approx(shift_s, abs=0.05)


def test_a_driver_on_this_hosts_clock_is_measured_and_kept() -> None:
    """The same host's clock: offset within a few ms, bounded from both sides, kept for the run."""
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(HOME, cfg), BusDriver(cfg) as client:
        clock = client.clock
    assert clock is not None and clock.samples >= 20
    assert clock.low <= 0.0 <= clock.high
    assert abs(clock.estimate) < 0.02


def test_the_offset_interval_holds_whatever_the_delays() -> None:
    """Delays of 0-200 ms on every exchange: the interval still holds the true offset (+0.3 s).

    One old state alone (the connect's former check) would have read a 0.2 s delay as a clock
    0.2 s behind; the interval cannot.
    """
    from drivers.clock import offset_interval

    rng = np.random.default_rng(3)
    offset, t = 300_000_000, 10**18
    states, probes = [], []
    for _ in range(25):
        t += 10_000_000
        delay = int(rng.uniform(0, 2e8))
        states.append((t + offset, t + delay))  # sent by the driver's clock, received by ours
        up, down = int(rng.uniform(0, 2e8)), int(rng.uniform(0, 2e8))
        probes.append((t, t + up + offset, t + up + down))
    got = offset_interval(states, probes)
    assert got.low <= 0.3 <= got.high
    assert got.beyond(0.1) and not got.beyond(0.35)
    with pytest.raises(ValueError, match="a clock stepped"):
        offset_interval([(t + 2 * 10**9, t)], [(t, t, t + 1000)])


def test_ten_connects_pass_beside_two_cpu_bound_processes() -> None:
    """Two busy processes on this 2-core machine: 10 connects in a row, none refused.

    The old check compared one state's age with the tolerance, and a busy machine's queues
    made a healthy driver on the same host look 0.11 s behind.
    """
    burn = "import time\nend = time.time() + 60\nwhile time.time() < end: pass\n"
    burners = [subprocess.Popen([sys.executable, "-c", burn]) for _ in range(2)]
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    try:
        with embedded_mock(HOME, cfg):
            offsets = []
            for _ in range(10):
                with BusDriver(cfg, timeout_s=5.0) as client:
                    offsets.append(client.clock)
    finally:
        for p in burners:
            p.kill()
            p.wait()
    assert len(offsets) == 10
    assert all(c.low <= 0.0 <= c.high and abs(c.estimate) < 0.1 for c in offsets)


def test_no_driver_can_skip_the_clamp() -> None:
    """A driver class of its own send_command is refused when the class is made."""
    from drivers.base import Driver

    with pytest.raises(TypeError, match="defines send_command"):

        class Reckless(MockDriver):
            def send_command(self, names, position, dt):
                return super().send_command(names, position, dt)

    assert Driver.send_command is MockDriver.send_command


def test_over_the_bus_what_is_sent_is_what_the_clamp_allows() -> None:
    """A target past the upper limits: the controller sends, and records, the clamped target.

    Within the limits and one velocity-capped step of the measured arm, never the request.
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    caps = np.array([j.velocity for j in LARM_LIMITS])
    with embedded_mock(HOME, cfg) as server, BusDriver(cfg) as client:
        q = client.read_state()
        sent = np.array(client.send_command(NAMES, UPPER + 1.0, 0.08).position)
        wait_for(lambda: server.stats["applied"] == 1)
    assert np.all(sent <= UPPER) and np.all(np.abs(sent - q) <= caps * 0.08 + 1e-12)
    assert not np.allclose(sent, UPPER + 1.0)


def test_the_controller_records_what_the_driver_applied_in_the_drivers_words() -> None:
    """A driver of a narrower limit clips a command the controller's own clamp let through.

    What was sent stays the controller's clamp; the driver's report says it clipped the
    command, names the joint and gives the target it took. A command stamped ahead of the
    driver's clock is reported as dropped ("future"), not as applied.
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(HOME, cfg) as server, BusDriver(cfg) as client:
        j0 = server.driver.limits[0]
        server.driver.limits = (j0._replace(upper=HOME[0] + 0.002), *server.driver.limits[1:])
        q = client.read_state()
        target = q + np.array([0.01, 0.005, 0, 0, 0, 0])
        sent = client.send_command(NAMES, target, 0.08)
        wait_for(lambda: server.stats["applied"] == 1)
        client.clock_ns = lambda: time.time_ns() + 10**9
        late = client.send_command(NAMES, q, 0.08)
        reports = client.reports(wait_s=5.0)
    np.testing.assert_allclose(sent.position, target)  # within the controller's own limits
    assert (sent.sequence, late.sequence) == (1, 2)
    assert [(r.sequence, r.outcome) for r in reports] == [(1, "clipped"), (2, "future")]
    assert reports[0].clipped == ("LARM_JOINT0",)
    assert reports[0].position[0] == HOME[0] + 0.002
    np.testing.assert_allclose(reports[0].position[1:], target[1:])
    assert reports[1].position == ()


def test_over_the_bus_no_setpoint_outruns_the_arms_velocity_limits(bus, arm_kinematics) -> None:
    """A target 0.3 rad away on every joint in one 80 ms command: no setpoint outruns the arm.

    Each 10 ms setpoint the driver gives the arm lies within the model's velocity limits of
    where the arm was (the twin's limits: the driver's own copy is what is under test).
    """
    _, server, ctl = bus
    steps = []
    execute = server.driver._execute

    def spy(position, dt):
        steps.append((server.driver.position, np.array(position), dt))
        return execute(position, dt)

    server.driver._execute = spy
    ctl.put(1, HOME - 0.3)
    wait_for(lambda: server.applied == [1])
    time.sleep(0.3)
    assert len(steps) > 10
    for before, target, dt in steps:
        assert np.all(np.abs(target - before) <= arm_kinematics.velocity * dt * (1 + 1e-9))
