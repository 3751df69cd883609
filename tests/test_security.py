"""The production zenoh config: only the controller's credentials put commands that apply."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from drivers.bus import BusConfig, open_session
from drivers.client import BusDriver
from drivers.errors import DriverLost
from drivers.limits import LARM_HOME
from drivers.protocol import (
    Attachment,
    CommandReport,
    decode_state,
    encode_command,
    encode_report,
)

from .conftest import RawController

HOME = np.array(LARM_HOME)
NAMES = tuple(f"LARM_JOINT{i}" for i in range(6))


def _raw_put(cfg: BusConfig, seq: int) -> None:
    ctl = RawController(cfg)
    try:
        time.sleep(0.2)  # the driver sees its tokens (where the access list lets them through)
        ctl.put(seq, HOME + 0.02)
        time.sleep(0.2)
    finally:
        ctl.close()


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
    """The controller's login reads joint states, has its commands applied and their reports.

    An observer's forged report of the same command never reaches the controller.
    """
    endpoint, server = production
    cfg = BusConfig(endpoint=endpoint, user="controller", password="c-secret")
    observer = BusConfig(endpoint=endpoint, user="observer", password="o-secret")
    with BusDriver(cfg) as client, open_session(observer, listen=False) as s:
        q = client.read_state()
        forged = CommandReport(gid=client.gid.hex(), sequence=1, outcome="rejected")
        s.put(cfg.report_key(), encode_report(forged))
        client.send_command(NAMES, q + 0.01, 0.08)
        reports = client.reports(wait_s=5.0)
    assert server.applied == [1]
    assert [(r.sequence, r.outcome) for r in reports] == [(1, "applied")]
    np.testing.assert_allclose(reports[0].position, q + 0.01)


def test_wrong_password_is_refused(production) -> None:
    """The controller's name with a wrong password gets no session."""
    endpoint, _ = production
    with pytest.raises(DriverLost):
        BusDriver(BusConfig(endpoint=endpoint, user="controller", password="nope")).connect()


def test_no_login_puts_joint_states_or_an_observer_commands(production) -> None:
    """An observer's joint state never reaches the controller; its command never applies.

    The controller's hand commands pass the access list (a pick closes the hand).
    """
    from drivers.protocol import encode_state

    endpoint, server = production
    observer = BusConfig(endpoint=endpoint, user="observer", password="o-secret")
    controller = BusConfig(endpoint=endpoint, user="controller", password="c-secret")
    forged = np.full(6, 0.777)
    with BusDriver(controller) as client, open_session(observer, listen=False) as s:
        seen = []
        sub = client._session.declare_subscriber(
            controller.state_key, lambda x: seen.append(x.payload.to_bytes())
        )
        for seq in range(10):
            s.put(
                observer.state_key,
                encode_state(NAMES, forged, np.zeros(6), time.time_ns()),
                attachment=Attachment(seq, time.time_ns(), os.urandom(16)).pack(),
            )
            s.put(
                observer.command_key,
                encode_command(NAMES, HOME + 0.02, 0.08, 0),
                attachment=Attachment(100 + seq, time.time_ns(), os.urandom(16)).pack(),
            )
            time.sleep(0.02)
        client.send_hand(0.03, 40.0)
        time.sleep(0.2)
        sub.undeclare()
        states = [np.asarray(decode_state(b).position[:6]) for b in seen]
    assert len(states) > 10
    assert not any(np.allclose(q, forged) for q in states)
    assert server.applied == []
    assert server.stats["hand-applied"] == 1


def test_an_observer_cannot_declare_presence_tokens(production) -> None:
    """An observer's controller and driver-kind tokens never reach anyone; the controller's do.

    Such tokens would let an observer hold the arm (the first controller present holds it) or
    pose as a driver of another kind, which makes every controller refuse to start.
    """
    endpoint, server = production
    observer = BusConfig(endpoint=endpoint, user="observer", password="o-secret")
    controller = BusConfig(endpoint=endpoint, user="controller", password="c-secret")
    with open_session(observer, listen=False) as s:
        zid = str(s.info.zid())
        forged = [
            s.liveliness().declare_token(observer.controller_key(zid)),
            s.liveliness().declare_token(observer.kind_key("hiro")),
        ]
        time.sleep(0.3)
        assert server.holder is None and not server._tokens
        with BusDriver(controller) as client:
            assert client.kind == "mock"  # the observer's "hiro" token never reached it
            assert server.holder == client.zid
            assert client.clock is not None and client.clock.high < 1.0  # the status answered
        for t in forged:
            t.undeclare()
