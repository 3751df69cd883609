"""The production zenoh config: only the controller's credentials put commands that apply."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from control.embedded import embedded_mock, free_loopback_endpoint
from drivers.bus import BusConfig, open_session
from drivers.client import BusDriver
from drivers.errors import DriverLost
from drivers.limits import LARM_HOME
from drivers.protocol import Attachment, encode_command

from .conftest import ROOT

HOME = np.array(LARM_HOME)
NAMES = tuple(f"LARM_JOINT{i}" for i in range(6))


@pytest.fixture
def production(tmp_path: Path):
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
    with embedded_mock(HOME, BusConfig(endpoint=endpoint, zenoh_config=conf)) as server:
        yield endpoint, server


def _raw_put(cfg: BusConfig, seq: int) -> None:
    with open_session(cfg, listen=False) as s:
        token = s.liveliness().declare_token(cfg.alive_key("controller"))
        s.put(
            cfg.command_key,
            encode_command(NAMES, HOME + 0.02, 0.08, 0),
            attachment=Attachment(seq, time.time_ns(), os.urandom(16)).pack(),
        )
        time.sleep(0.2)
        token.undeclare()


def test_no_credentials_get_no_session(production) -> None:
    """Without a user and password the driver refuses the link: nothing can be put."""
    endpoint, server = production
    with pytest.raises(DriverLost, match="credentials refused"):
        _raw_put(BusConfig(endpoint=endpoint), 1)
    assert server.applied == []


def test_driver_credentials_cannot_command(production) -> None:
    """Logged in as the driver, a put on the command key is dropped by the access list.

    The same put with the controller's credentials applies: the drop is the access list's.
    """
    endpoint, server = production
    _raw_put(BusConfig(endpoint=endpoint, user="driver", password="d-secret"), 1)
    time.sleep(0.1)
    assert server.applied == []
    _raw_put(BusConfig(endpoint=endpoint, user="controller", password="c-secret"), 2)
    assert server.applied == [2]


def test_controller_credentials_command_and_read_states(production) -> None:
    """The controller's login both reads joint states and has its commands applied."""
    endpoint, server = production
    cfg = BusConfig(endpoint=endpoint, user="controller", password="c-secret")
    with BusDriver(cfg) as client:
        q = client.read_state()
        client.send_command(NAMES, q + 0.01, 0.08)
        deadline = time.monotonic() + 1.0
        while not server.applied and time.monotonic() < deadline:
            time.sleep(0.01)
    assert server.applied == [0]


def test_wrong_password_is_refused(production) -> None:
    """The controller's name with a wrong password gets no session."""
    endpoint, _ = production
    with pytest.raises(DriverLost):
        BusDriver(BusConfig(endpoint=endpoint, user="controller", password="nope")).connect()
