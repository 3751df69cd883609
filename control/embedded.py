"""An embedded driver: `drivers serve --driver mock` on a thread, on a free loopback port.

``control servo --driver mock`` then talks to it over zenoh exactly as it would to a separate
process or the robot, so the one-command demo exercises the real bus.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from drivers.bus import BusConfig
from drivers.mock import MockDriver
from drivers.server import DriverServer
from twin.rerun_sink import free_port


def free_loopback_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 whose port was free a moment ago."""
    return f"tcp/127.0.0.1:{free_port()}"


@contextmanager
def embedded_mock(
    initial: Sequence[float], cfg: BusConfig, noise: float = 0.0, **server: Any
) -> Iterator[DriverServer]:
    """Serve a mock arm starting at ``initial`` on ``cfg.endpoint`` until the block ends.

    ``noise`` is the mock's measurement noise [rad] (encoder-level: 5e-4 rad moves the hand
    about 0.3 mm); ``server`` goes to :class:`drivers.server.DriverServer` (a test shifts its
    clock).
    """
    stop, ready = threading.Event(), threading.Event()
    with MockDriver(initial, noise=noise) as arm:
        server = DriverServer(arm, cfg, **server)
        thread = threading.Thread(target=server.serve, args=(stop, ready), daemon=True)
        thread.start()
        if not ready.wait(10.0):
            raise RuntimeError(f"embedded driver did not start on {cfg.endpoint}")
        try:
            yield server
        finally:
            stop.set()
            thread.join(5.0)
