"""The driver interface every robot backend implements.

The servo loop and ``drivers serve`` only use these methods, so the in-process mock, the HIRO
driver and the bus proxy are interchangeable. ``send_command`` is the base class's own: it
applies :func:`drivers.safety.clamp_command` with the driver's limits from where its arm is, then
hands the clamped target to the implementation's ``_execute``, and returns what it executed. A
subclass cannot skip the clamp: defining ``send_command`` is refused when the class is made.
Every hand command goes through :func:`drivers.hand.validate_hand`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from enum import StrEnum

import numpy as np

from .errors import NotConnectedError
from .hand import HandCommand
from .limits import LARM_LIMITS, JointLimit
from .safety import Clamped, clamp_command


class DriverKind(StrEnum):
    """What drives the arm: ``--driver`` of ``drivers serve`` and of the control commands."""

    mock = "mock"
    hiro = "hiro"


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

    def send_command(self, names: Sequence[str], position: Sequence[float], dt: float) -> Clamped:
        """Clamp a position target to this driver's limits and caps, then execute it in ``dt`` [s].

        The step is bounded from :meth:`_clamp_origin` (where the arm is). Returns what was
        executed and which joints were clipped.

        Raises:
            CommandRejected: wrong joint names or count, a non-finite value, or an arm
                position that is not finite.
        """
        self.require_connected()
        applied = clamp_command(names, position, self._clamp_origin(), self.limits, dt)
        self._execute(applied.position, dt)
        return applied

    @abstractmethod
    def _clamp_origin(self) -> Sequence[float]:
        """Where the arm is [rad]: what the velocity caps bound a step from."""

    @abstractmethod
    def _execute(self, position: tuple[float, ...], dt: float) -> None:
        """Move towards ``position`` [rad], already clamped, to be reached within ``dt`` [s]."""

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
