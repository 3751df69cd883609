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
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .errors import DriverError, DriverLost
from .protocol import (
    COMMAND_TOPIC,
    DISTROS,
    GRIPPER_COMMAND,
    HAND_TOPIC,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    ROS1,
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
    distro: str = Field("jazzy", description="ROS 2 distro of the ROS nodes (see DISTROS)")
    lease_ms: int = Field(1000, gt=0, description="transport lease: a hung peer is dropped [ms]")
    zenoh_config: Path | None = Field(None, description="JSON5 file merged first (auth, ACL, TLS)")
    user: str | None = Field(None, description="user/password authentication: user")
    password: str | None = Field(None, description="user/password authentication: password")

    connect: str | None = Field(
        None, description="the driver joins this router (e.g. rmw_zenohd) instead of being one"
    )

    @field_validator("distro")
    @classmethod
    def _known_distro(cls, v: str) -> str:
        if v not in DISTROS or v in ROS1:
            raise ValueError(
                f"unknown ROS 2 distro {v!r}; known: {', '.join(sorted(set(DISTROS) - ROS1))}"
            )
        return v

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

    def controller_key(self, zid: str) -> str:
        """Liveliness token of the controller whose zenoh session is ``zid`` (``*``: any)."""
        return f"{self.alive_key('controller')}/{zid}"

    def status_key(self) -> str:
        """The driver's queryable: its clock, who holds the arm, what it dropped."""
        return "/".join(p for p in (str(self.domain), self.namespace, "driver", "status") if p)

    def report_key(self) -> str:
        """Where the driver reports what it did with each arm command."""
        return "/".join(p for p in (str(self.domain), self.namespace, "driver", "reports") if p)

    def kind_key(self, kind: str) -> str:
        """Liveliness token naming what the driver drives (``*`` matches any)."""
        return f"{self.alive_key('driver')}-kind/{kind}"

    def root_key(self) -> str:
        """Everything of this robot, for recorders."""
        return "/".join(p for p in (str(self.domain), self.namespace, "**") if p)


def session_config(cfg: BusConfig, listen: bool) -> zenoh.Config:
    """A zenoh config for the driver (``listen``) or for the others.

    By default the driver is the router (as rmw_zenohd is) listening on ``cfg.endpoint``, and
    everyone else a client of it: all traffic passes the driver's session, where the
    access-control list applies. With ``cfg.connect`` the driver too is a client, of an
    existing router (an rmw_zenohd on the robot PC), whose config then holds the ACL; the
    others connect to that router at ``cfg.endpoint``.
    """
    conf = zenoh.Config.from_file(str(cfg.zenoh_config)) if cfg.zenoh_config else zenoh.Config()
    router = listen and cfg.connect is None
    conf.insert_json5("mode", '"router"' if router else '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(cfg.lease_ms))
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    dial = cfg.connect if listen else cfg.endpoint
    conf.insert_json5("listen/endpoints", json.dumps([cfg.endpoint] if router else []))
    conf.insert_json5("connect/endpoints", "[]" if router else json.dumps([dial]))
    if cfg.user is not None:
        conf.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": cfg.user, "password": cfg.password})
        )
    return conf


def bus_config(**fields: object) -> BusConfig:
    """Bus settings from command-line values.

    Raises:
        ValueError: ``<field>: <why>`` for the first bad value (an unknown distro), one line.
    """
    try:
        return BusConfig(**fields)
    except ValidationError as err:
        e = err.errors()[0]
        raise ValueError(f"{e['loc'][0]}: {e['msg'].removeprefix('Value error, ')}") from None


def open_session(cfg: BusConfig, listen: bool) -> zenoh.Session:
    """Open a session; the caller closes it (or uses it as a context manager).

    Raises:
        DriverLost: a client found no driver at the endpoint (or was refused by it).
        DriverError: the driver could not listen there (or reach the router it joins).
    """
    try:
        return zenoh.open(session_config(cfg, listen))
    except zenoh.ZError as err:
        first = str(err).split(" at /")[0]
        if listen and cfg.connect is not None:
            raise DriverError(f"cannot join the router at {cfg.connect}: {first}") from None
        if listen:
            raise DriverError(f"cannot listen on {cfg.endpoint}: {first}") from None
        raise DriverLost(
            f"no driver reachable at {cfg.endpoint} (not running, or credentials refused): {first}"
        ) from None
