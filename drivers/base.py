"""The driver interface every robot backend implements.

The servo loop and ``drivers serve`` only use these methods, so the in-process mock, the HIRO
driver and the bus proxy are interchangeable. ``send_command`` is the base class's own: it
applies :func:`drivers.safety.clamp_command` with the driver's limits from where its arm is, then
hands the clamped target to the implementation's ``_execute``, and returns what it sent. A
subclass cannot skip the clamp: defining ``send_command`` is refused when the class is made.
In process, what was sent is what the arm executes; a driver at the other end of the bus says
what it applied itself (:meth:`Driver.reports`). Every hand command goes through
:func:`drivers.hand.validate_hand`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from .errors import NotConnectedError
from .hand import HandCommand
from .limits import LARM_LIMITS, JointLimit
from .protocol import CommandReport
from .safety import clamp_command


class DriverKind(StrEnum):
    """What drives the arm: ``--driver`` of ``drivers serve`` and of the control commands."""

    mock = "mock"
    hiro = "hiro"
    sim = "sim"  # the simulated cell, served by `cell serve`: its fingers stop on objects


class Sent(NamedTuple):
    """An arm command as this side sent it: after this side's clamp."""

    sequence: int  # its number: the wire's over the bus, counted from 1 in process
    position: tuple[float, ...]  # [rad]
    clipped: tuple[str, ...]  # the joints this side's clamp clipped to the position limits


class Driver(ABC):
    """A left arm that takes position commands and reports joint positions.

    Args:
        limits: the limits this driver enforces (its own copy by default).
    """

    #: What drives the arm: "mock" or "hiro" (a bus proxy reports its remote driver's).
    kind = "unknown"

    def __init__(self, limits: Sequence[JointLimit] = LARM_LIMITS) -> None:
        self.limits = tuple(limits)
        self.joint_names = tuple(j.name for j in self.limits)
        self._sent = 0  # the number of the last arm command sent

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        if "send_command" in vars(cls):
            raise TypeError(
                f"{cls.__name__} defines send_command: a driver implements _execute, and the "
                "safety clamp in Driver.send_command is not its to skip"
            )

    @abstractmethod
    def connect(self) -> None:
        """Start talking to the arm."""

    @abstractmethod
    def disconnect(self) -> None:
        """Stop talking to the arm; it keeps its last target."""

    @property
    @abstractmethod
    def is_connected(self) -> bool:
        """Whether commands are accepted."""

    def require_connected(self) -> None:
        """Raise NotConnectedError unless connected."""
        if not self.is_connected:
            raise NotConnectedError(f"{type(self).__name__} is not connected")

    @abstractmethod
    def read_state(self) -> np.ndarray:
        """Measured joint positions [rad], in ``joint_names`` order."""

    def send_command(self, names: Sequence[str], position: Sequence[float], dt: float) -> Sent:
        """Clamp a position target to this driver's limits and caps, then execute it in ``dt`` [s].

        The step is bounded from :meth:`_clamp_origin` (where the arm is). Returns what was
        sent, its number and which joints were clipped.

        Raises:
            CommandRejected: wrong joint names or count, a non-finite value, or an arm
                position that is not finite.
        """
        self.require_connected()
        clamped = clamp_command(names, position, self._clamp_origin(), self.limits, dt)
        sequence = self._execute(clamped.position, dt)
        return Sent(sequence, clamped.position, clamped.clipped)

    def reports(self, wait_s: float = 0.0) -> list[CommandReport] | None:
        """What the driver did with each command sent since connect, in its own words.

        None in process: there what :meth:`send_command` returned is what the arm executed.
        A driver across the bus reports each command; ``wait_s`` [s] waits for the reports of
        the commands sent so far.
        """
        return None

    @abstractmethod
    def _clamp_origin(self) -> Sequence[float]:
        """Where the arm is [rad]: what the velocity caps bound a step from."""

    @abstractmethod
    def _execute(self, position: tuple[float, ...], dt: float) -> int:
        """Move towards ``position`` [rad], already clamped, within ``dt`` [s]; its number."""

    def _number(self) -> int:
        """The next command's number (from 1, as rmw_zenoh's publishers number)."""
        self._sent += 1
        return self._sent

    @property
    def commands_sent(self) -> int:
        """How many arm commands were sent since the driver was made."""
        return self._sent

    @abstractmethod
    def send_hand(self, width: float, effort: float) -> HandCommand:
        """Open or close the hand to a pad gap ``width`` [m] with ``effort`` [%]; refuses bad ones.

        Raises:
            CommandRejected: a width outside 0-115.8 mm, an effort outside 1-100 %, or NaN.
        """

    @abstractmethod
    def read_hand(self) -> np.ndarray | None:
        """Measured finger joints [rad] in ``drivers.hand.HAND_JOINTS`` order; None if unknown."""

    def read_body(self) -> dict[str, float]:
        """The robot's other measured joints [rad] (torso, head, right arm), where known.

        The twin sets its robot to them, so a turned chest or a raised right arm is where the
        real one is. The mock reports none: its twin stays at the home pose.
        """
        return {}

    @abstractmethod
    def hold(self) -> None:
        """Stop where the arm is."""

    @abstractmethod
    def advance(self, duration: float) -> None:
        """Let ``duration`` seconds pass (simulated by the mock, real elsewhere)."""

    @contextmanager
    def keep_alive(self, period: float) -> Iterator[None]:
        """Keep the arm commanded where it stands while the controller computes.

        Nothing to do in process: only a driver behind a watchdog (the bus) needs it.
        """
        yield

    def command_faults(self) -> dict[str, int]:
        """The controller's commands the driver dropped, by reason; none in process."""
        return {}

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


class SessionDriver(Driver):
    """A driver that talks through one zenoh session (the bus client, the HIRO bridge).

    ``connect`` opens ``_session`` and lists what it declares in ``_entities``; disconnecting
    undeclares them and closes the session.
    """

    _session = None  # zenoh.Session while connected
    _entities: tuple = ()

    def disconnect(self) -> None:
        """Undeclare everything and close the session; the arm keeps its last target."""
        if self._session is None:
            return
        for entity in self._entities:
            entity.undeclare()
        self._session.close()
        self._session, self._entities = None, ()

    @property
    def is_connected(self) -> bool:
        """Whether the session is open."""
        return self._session is not None


class LocalDriver(Driver):
    """A driver whose arm lives in this process (the mock, the simulated cell's).

    Connecting only makes it accept commands; disconnected, the arm holds where it is.
    """

    _connected = False

    def connect(self) -> None:
        """Start accepting commands."""
        self._connected = True

    def disconnect(self) -> None:
        """Stop accepting commands; the arm holds its position."""
        self._connected = False

    @property
    def is_connected(self) -> bool:
        """Whether commands are accepted."""
        return self._connected
