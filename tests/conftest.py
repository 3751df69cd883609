"""Shared fixtures: heavy models load once per session."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from perception import Scene, scene_from_dict  # noqa: E402
from twin.examples import EXAMPLE_SCENE  # noqa: E402, F401 (the tests' example scene)

ROOT = Path(__file__).resolve().parents[1]


def _cli(module: str, args: tuple[str, ...], timeout: float, env: dict | None):
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        text=True,
        capture_output=True,
        env={**os.environ, "MUJOCO_GL": "egl", **(env or {})},
        timeout=timeout,
    )


def run_twin(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``twin ARGS...`` as a user types it, from the repository root, output captured."""
    return _cli("twin.cli", args, timeout, None)


def run_control(
    *args: str, timeout: float = 180, env: dict | None = None
) -> subprocess.CompletedProcess:
    """``control ARGS...`` as a user types it (``env`` added to the environment)."""
    return _cli("control.cli", args, timeout, env)


@pytest.fixture(scope="session")
def example_scene_dict() -> dict:
    return json.loads(EXAMPLE_SCENE.read_text())


@pytest.fixture(scope="session")
def example_scene(example_scene_dict: dict) -> Scene:
    return scene_from_dict(example_scene_dict)


@pytest.fixture(scope="session")
def arm_kinematics():
    from twin.kinematics import ArmKinematics

    return ArmKinematics()


@contextmanager
def driver_process(endpoint: str) -> Iterator[subprocess.Popen]:
    """`drivers serve --driver mock` as a separate process, yielded once it listens."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.cli", "serve", "--endpoint", endpoint],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert "listening" in proc.stdout.readline()
        yield proc
    finally:
        proc.kill()
        proc.wait(10)


@pytest.fixture
def production(tmp_path: Path):
    """A mock driver behind config/zenoh-production.json5: (endpoint, server).

    Logins: controller/c-secret, observer/o-secret, driver/d-secret.
    """
    import numpy as np

    from control.embedded import embedded_mock, free_loopback_endpoint
    from drivers.bus import BusConfig
    from drivers.limits import LARM_HOME

    users = tmp_path / "users.txt"
    users.write_text("controller:c-secret\nobserver:o-secret\ndriver:d-secret\n")
    text = (ROOT / "config" / "zenoh-production.json5").read_text()
    conf = tmp_path / "zenoh.json5"
    conf.write_text(
        text.replace("/etc/twinservo/zenoh-users.txt", str(users)).replace(
            "CHANGE-ME-driver", "d-secret"
        )
    )
    endpoint = free_loopback_endpoint()
    cfg = BusConfig(endpoint=endpoint, zenoh_config=conf)
    with embedded_mock(np.array(LARM_HOME), cfg) as server:
        yield endpoint, server


@pytest.fixture
def bus():
    """A mock driver on a free loopback port and a :class:`RawController` holding its arm.

    Yields (bus config, the driver's server, the controller).
    """
    import time

    import numpy as np

    from control.embedded import embedded_mock, free_loopback_endpoint
    from drivers.bus import BusConfig
    from drivers.limits import LARM_HOME

    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(np.array(LARM_HOME), cfg) as server:
        ctl = RawController(cfg)
        deadline = time.monotonic() + 5.0
        while not server.controller_present:
            assert time.monotonic() < deadline, "the driver never saw the controller"
            time.sleep(0.002)
        yield cfg, server, ctl
        ctl.close()


class RawController:
    """A controller that publishes hand-made commands (sequence numbers and stamps of its choosing).

    It announces itself as our controller does (its liveliness token and its node's publisher
    tokens in rmw_zenoh's graph), so the driver lets it hold the arm; ``gid`` and ``hand_gid``
    are its publishers' GIDs.
    """

    def __init__(self, cfg, name: str = "raw_controller") -> None:
        from drivers.bus import open_session
        from drivers.graph import Node
        from drivers.protocol import COMMAND_TOPIC, HAND_TOPIC

        self.cfg = cfg
        self.session = open_session(cfg, listen=False)
        self.zid = str(self.session.info.zid())
        self.node = Node(self.session, cfg, name)
        self.gid = self.node.endpoint("MP", COMMAND_TOPIC).gid
        self.hand_gid = self.node.endpoint("MP", HAND_TOPIC).gid
        self.token = self.session.liveliness().declare_token(cfg.controller_key(self.zid))
        self.pub = self.session.declare_publisher(cfg.command_key)
        self.hand_pub = self.session.declare_publisher(cfg.hand_key)

    def put(self, seq: int, q, stamp_ns: int | None = None, time_from_start: float = 0.08):
        """Publish a one-point command."""
        from drivers.protocol import encode_command

        self.put_raw(seq, encode_command(self.names, q, time_from_start, 0), stamp_ns)

    def put_raw(self, seq: int, payload: bytes, stamp_ns: int | None = None) -> None:
        """Publish ``payload`` on the command key with our attachment."""
        import time

        from drivers.protocol import Attachment

        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        self.pub.put(payload, attachment=Attachment(seq, stamp, self.gid).pack())

    @property
    def names(self) -> tuple[str, ...]:
        from drivers.limits import LARM_LIMITS

        return tuple(j.name for j in LARM_LIMITS)

    def close(self) -> None:
        self.session.close()
