"""Commands as a trajectory client sends them, and the gate that no single message switches off."""

from __future__ import annotations

import time

import numpy as np
import pytest

from control.embedded import embedded_mock, free_loopback_endpoint
from drivers.bus import BusConfig, open_session
from drivers.client import BusDriver
from drivers.errors import ArmBusy, CommandRejected
from drivers.limits import LARM_HOME, LARM_LIMITS
from drivers.protocol import Attachment, encode_trajectory
from drivers.safety import MAX_STEP_S, check_start, check_trajectory

from .conftest import RawController
from .test_bus import wait_for
from .test_graph import _ros_controller

NAMES = tuple(j.name for j in LARM_LIMITS)
HOME = np.array(LARM_HOME)
CAPS = np.array([j.velocity for j in LARM_LIMITS])


def _points(n: int = 5, step: float = 0.005, dt: float = 0.2) -> list[tuple[np.ndarray, float]]:
    """``n`` points moving joints 0-2 by ``step`` rad each ``dt`` s (0.025 rad/s by default)."""
    direction = np.array([1.0, -1.0, 1.0, 0.0, 0.0, 0.0])
    return [(HOME + direction * step * (k + 1), dt * (k + 1)) for k in range(n)]


def test_a_foreign_five_point_trajectory_is_followed_within_1_mrad() -> None:
    """An rmw_zenoh-style node's 5-point JointTrajectory moves the mock arm through each point.

    At each point's time the measured joints are within 1 mrad of it (the mock's tracking lag
    at 10 mrad/s is about 0.2 mrad, and a driver cycle 50 ms late on a busy machine adds 0.5),
    and the arm ends at the last point.
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    points = _points(step=0.002)
    with embedded_mock(HOME, cfg) as server, open_session(cfg, listen=False) as s:
        pub, tokens = _ros_controller(s)
        wait_for(lambda: server.controller_present)
        s.put(
            cfg.command_key,
            encode_trajectory(NAMES, points, 0),
            attachment=Attachment(1, time.time_ns(), pub.gid).pack(),
        )
        wait_for(lambda: server.applied == [1])
        t0, seen = server._segment.t0, []
        while time.monotonic() - t0 < points[-1][1] + 0.15:
            seen.append((time.monotonic() - t0, server.driver.read_state()))
            time.sleep(0.002)
        for t in tokens:
            t.undeclare()
    times = np.array([t for t, _ in seen])
    for q, t in points:
        measured = seen[int(np.argmin(np.abs(times - t)))][1]
        assert np.abs(measured - q).max() < 1e-3, (t, measured - q)
    np.testing.assert_allclose(seen[-1][1], points[-1][0], atol=1e-4)
    assert server.stats["rejected"] == 0


def test_a_trajectory_whose_second_point_breaks_the_cap_is_rejected_before_any_motion(
    bus,
) -> None:
    """Point 1 asks joint 0 for twice its cap: the whole trajectory is dropped, the arm unmoved."""
    _, server, ctl = bus
    points = _points()
    fast = points[0][0].copy()
    fast[0] += 2 * CAPS[0] * 0.2
    points[1] = (fast, points[1][1])
    ctl.put_raw(1, encode_trajectory(NAMES, points, 0))
    wait_for(lambda: server.stats["rejected"] == 1)
    time.sleep(0.1)
    assert server.applied == []
    np.testing.assert_array_equal(server.driver.read_state(), HOME)
    assert server.session_stats[ctl.zid]["rejected"] == 1


def test_trajectory_checks_name_the_bad_point() -> None:
    """Limits, times and the reach of the first point: each refused with the point's number."""
    good = _points()
    check_trajectory(NAMES, good, LARM_LIMITS)
    beyond = [(p.copy(), t) for p, t in good]
    beyond[3][0][1] = LARM_LIMITS[1].upper + 0.01
    with pytest.raises(CommandRejected, match="point 3: LARM_JOINT1 outside the position limits"):
        check_trajectory(NAMES, beyond, LARM_LIMITS)
    backwards = list(good)
    backwards[2] = (good[2][0], good[1][1])
    with pytest.raises(CommandRejected, match="point 2: time_from_start 0.4 s not after 0.4 s"):
        check_trajectory(NAMES, backwards, LARM_LIMITS)
    far = HOME + 0.5
    with pytest.raises(CommandRejected, match="point 0 not reachable in 0.2 s"):
        check_start(far, 0.2, HOME, LARM_LIMITS)
    check_start(HOME + CAPS * 0.2, 0.2, HOME, LARM_LIMITS)  # at the cap: reachable


def test_a_new_trajectory_replaces_the_running_one_from_where_the_arm_is(bus) -> None:
    """A second trajectory sent half-way: the arm turns to it from where it was, no jump."""
    _, server, ctl = bus
    ctl.put_raw(1, encode_trajectory(NAMES, _points(n=5, step=0.01), 0))
    wait_for(lambda: server.applied == [1])
    time.sleep(0.45)
    direction = np.array([1.0, -1.0, 1.0, 0.0, 0.0, 0.0])
    back = [(HOME + direction * 0.01, 0.3), (HOME, 0.6)]
    ctl.put_raw(2, encode_trajectory(NAMES, back, 0))
    wait_for(lambda: server.applied == [1, 2])
    seen = []
    for _ in range(150):
        seen.append(server.driver.read_state())
        time.sleep(0.005)
    steps = np.abs(np.diff(np.array(seen), axis=0)).max()
    assert steps < 0.004
    np.testing.assert_allclose(seen[-1], HOME, atol=1e-4)


def test_a_command_stamped_in_the_future_is_dropped(bus) -> None:
    """Stamped an hour ahead (it would never turn stale): dropped as "future", the arm unmoved."""
    _, server, ctl = bus
    ctl.put(1, HOME + 0.3, stamp_ns=time.time_ns() + 3600 * 10**9)
    wait_for(lambda: server.stats["future"] == 1)
    assert server.applied == []


def test_a_step_longer_than_a_few_periods_is_rejected(bus) -> None:
    """time_from_start of 1e6 s (it would disable the "no command" hold): rejected."""
    _, server, ctl = bus
    ctl.put(1, HOME + 0.01, time_from_start=1e6)
    ctl.put(2, HOME + 0.01, time_from_start=MAX_STEP_S + 0.01)
    wait_for(lambda: server.stats["rejected"] == 2)
    ctl.put(3, HOME + 0.01, time_from_start=MAX_STEP_S)
    wait_for(lambda: server.applied == [3])


def test_a_forged_sequence_jump_does_not_starve_later_commands(bus) -> None:
    """One command with the controller's GID and sequence 2^62: dropped; the next ones apply."""
    _, server, ctl = bus
    ctl.put(1, HOME + 0.01)
    ctl.put(2**62, HOME + 0.2)
    for seq in (2, 3):
        ctl.put(seq, HOME + 0.01 * seq)
    wait_for(lambda: server.applied[-1:] == [3])
    assert server.stats["sequence-jump"] == 1 and server.stats["out-of-order"] == 0
    assert server.session_stats[ctl.zid]["sequence-jump"] == 1


def test_a_second_controller_is_refused_naming_who_holds_the_arm(bus) -> None:
    """While one controller holds the arm, a second is refused at connect, its commands dropped.

    Once the first's tokens are gone, the second takes the arm.
    """
    cfg, server, first = bus
    second = RawController(cfg, "second_controller")
    try:
        wait_for(lambda: second.gid in server._gids)
        second.put(1, HOME + 0.05)
        wait_for(lambda: server.stats["not-holder"] == 1)
        with pytest.raises(ArmBusy, match=r"held by raw_controller \(zenoh session "):
            BusDriver(cfg).connect()
        first.close()
        wait_for(lambda: server.holder == second.zid)
        second.put(2, HOME + 0.01)
        wait_for(lambda: server.applied == [2])
    finally:
        second.close()
    assert server.applied == [2]


def test_a_20_mb_command_is_dropped_unread(monkeypatch) -> None:
    """20 MB on the command key: dropped as malformed by its size, never decoded."""
    import drivers.protocol as protocol
    from drivers.mock import MockDriver
    from drivers.server import DriverServer

    decoded = []
    monkeypatch.setattr(protocol, "_decode", lambda *a: decoded.append(a))
    arm = MockDriver(HOME)
    arm.connect()
    server = DriverServer(arm, BusConfig())
    gid = bytes(16)
    server._gids[gid] = server.holder = "session"
    why = server.receive(b"\x00" * (20 * 1024 * 1024), Attachment(1, time.time_ns(), gid).pack())
    assert why == "malformed" and decoded == []
    assert server.session_stats["session"]["malformed"] == 1


def test_control_pick_against_a_held_arm_is_one_line_naming_the_holder(bus, tmp_path) -> None:
    """`control pick --connect` while another controller holds the arm: exit 2, nothing moved."""
    from .conftest import EXAMPLE_SCENE, run_control

    cfg, server, _ = bus
    proc = run_control(
        "pick", "--driver", "mock", "--connect", cfg.endpoint, "--policy", "oracle",
        "--scene", str(EXAMPLE_SCENE), "--out", str(tmp_path / "pick"),
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "is held by raw_controller (zenoh session " in lines[0], lines
    assert server.applied == [] and server.stats["hand-applied"] == 0


def test_a_controller_that_leaves_mid_trajectory_is_held_at_once(bus) -> None:
    """Its tokens gone 0.3 s into a 3 s trajectory: held long before the trajectory's end.

    The "no command" watchdog alone would have waited for the end; the hold is the presence
    check's ("controller gone").
    """
    _, server, ctl = bus
    ctl.put_raw(1, encode_trajectory(NAMES, _points(n=10, step=0.003, dt=0.3), 0))
    wait_for(lambda: server.applied == [1])
    time.sleep(0.3)
    left = time.monotonic()
    ctl.close()
    wait_for(lambda: server.stats["held: controller gone"] == 1, timeout=2.0)
    assert time.monotonic() - left < 1.5  # the trajectory had 2.7 s to go
    q = server.driver.read_state()
    time.sleep(0.2)
    np.testing.assert_allclose(server.driver.read_state(), q, atol=1e-6)
