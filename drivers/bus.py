"""Zenoh sessions and key names shared by the driver and the controller.

Defaults are safe: the driver listens on loopback only (zenoh alone would listen on every
interface), multicast scouting is off, and a 1 s lease notices a hung peer quickly (zenoh's
default is 10 s). Presence is a liveliness token per role; the watchdog, not presence, holds
the robot.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from .errors import DriverError, DriverLost
from .protocol import (
    COMMAND_TOPIC,
    GRIPPER_COMMAND,
    HAND_TOPIC,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    STATE_TOPIC,
    topic_key,
)

Role = Literal["driver", "controller", "observer"]


class BusConfig(BaseModel):
    """Where and how the driver and the controller meet."""

    model_config = ConfigDict(extra="forbid")

    endpoint: str = Field("tcp/127.0.0.1:7447", description="the driver listens, others connect")
    domain: int = Field(0, ge=0, le=232, description="ROS_DOMAIN_ID of the keys")
    namespace: str = Field("hiro", description="ROS namespace of the keys")
    distro: str = Field("jazzy", description="ROS 2 distro whose type hashes the keys carry")
    lease_ms: int = Field(1000, gt=0, description="transport lease: a hung peer is dropped [ms]")
    zenoh_config: Path | None = Field(None, description="JSON5 file merged first (auth, ACL, TLS)")
    user: str | None = Field(None, description="user/password authentication: user")
    password: str | None = Field(None, description="user/password authentication: password")

    @property
    def command_key(self) -> str:
        """Key of the position commands."""
        return topic_key(COMMAND_TOPIC, JOINT_TRAJECTORY, self.domain, self.namespace, self.distro)

    @property
    def hand_key(self) -> str:
        """Key of the hand commands."""
        return topic_key(HAND_TOPIC, GRIPPER_COMMAND, self.domain, self.namespace, self.distro)

    @property
    def state_key(self) -> str:
        """Key of the joint states."""
        return topic_key(STATE_TOPIC, JOINT_STATE, self.domain, self.namespace, self.distro)

    def alive_key(self, role: Role) -> str:
        """Liveliness token of a role."""
        return "/".join(p for p in (str(self.domain), self.namespace, "alive", role) if p)

    def kind_key(self, kind: str) -> str:
        """Liveliness token naming what the driver drives (``*`` matches any)."""
        return f"{self.alive_key('driver')}-kind/{kind}"

    def root_key(self) -> str:
        """Everything of this robot, for recorders."""
        return "/".join(p for p in (str(self.domain), self.namespace, "**") if p)


def session_config(cfg: BusConfig, listen: bool) -> zenoh.Config:
    """A zenoh config that listens on (driver) or connects to (others) ``cfg.endpoint``."""
    conf = zenoh.Config.from_file(str(cfg.zenoh_config)) if cfg.zenoh_config else zenoh.Config()
    # The driver is the router (like rmw_zenohd), everyone else a client of it: all traffic
    # passes the driver's session, which is where the access-control list applies.
    conf.insert_json5("mode", '"router"' if listen else '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(cfg.lease_ms))
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([cfg.endpoint]))
        conf.insert_json5("connect/endpoints", "[]")
    else:
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("connect/endpoints", json.dumps([cfg.endpoint]))
    if cfg.user is not None:
        conf.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": cfg.user, "password": cfg.password})
        )
    return conf


def open_session(cfg: BusConfig, listen: bool) -> zenoh.Session:
    """Open a session; the caller closes it (or uses it as a context manager).

    Raises:
        DriverLost: a client found no driver at the endpoint (or was refused by it).
        DriverError: the driver could not listen there.
    """
    try:
        return zenoh.open(session_config(cfg, listen))
    except zenoh.ZError as err:
        first = str(err).split(" at /")[0]
        if listen:
            raise DriverError(f"cannot listen on {cfg.endpoint}: {first}") from None
        raise DriverLost(
            f"no driver reachable at {cfg.endpoint} (not running, or credentials refused): {first}"
        ) from None
