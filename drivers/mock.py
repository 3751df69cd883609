"""The mock driver: HIRO's left arm simulated at the joint level.

Position tracking through a first-order lag with time constant ``tau``, capped by the velocity
limits and held inside the position limits, with optional measurement noise: what a real arm
does with a position command, so the servo loop meets tracking lag and saturation. Its hand's
proximal finger angle follows the commanded width the same way, at the finger joints' speed, and
stops at their range (the mock has nothing to close on: the twin's physics judges a grasp).
Time is explicit (:meth:`advance`), so a run is reproducible and can go faster than real time.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .base import LocalDriver
from .hand import FINGER_VELOCITY, HAND_OPEN, HandCommand, proximal_angle, validate_hand
from .limits import LARM_LIMITS, JointLimit


class MockDriver(LocalDriver):
    """Simulated arm behind the driver interface.

    Args:
        initial: starting joint positions [rad].
        hand: starting pad gap [m] (HandOpen by default).
        limits: the driver's joint limits (its own copy by default).
        tau: first-order tracking time constant [s].
        rate_hz: internal simulation rate [Hz]; HIRO's controller runs at 200 Hz.
        noise: standard deviation of the measurement noise [rad].
        seed: seed of the noise.
    """

    kind = "mock"

    def __init__(
        self,
        initial: Sequence[float],
        limits: Sequence[JointLimit] = LARM_LIMITS,
        tau: float = 0.02,
        rate_hz: float = 200.0,
        noise: float = 0.0,
        seed: int = 0,
        hand: float = HAND_OPEN,
    ) -> None:
        super().__init__(limits)
        self._lower = np.array([j.lower for j in self.limits])
        self._upper = np.array([j.upper for j in self.limits])
        self._vmax = np.array([j.velocity for j in self.limits])
        self._q = np.clip(np.asarray(initial, dtype=float), self._lower, self._upper)
        self._target = self._q.copy()
        self._finger = self._finger_target = proximal_angle(hand)
        self.hand_command = HandCommand(hand, 100.0)
        self.tau, self.dt, self.noise = tau, 1.0 / rate_hz, noise
        self._rng = np.random.default_rng(seed)
        self.time = 0.0

    @property
    def position(self) -> np.ndarray:
        """Where the simulated arm truly is [rad] (what a camera sees; no measurement noise)."""
        return self._q.copy()

    def read_state(self) -> np.ndarray:
        """Measured joint positions [rad]."""
        self.require_connected()
        return (
            self._q + self._rng.normal(0.0, self.noise, self._q.size)
            if self.noise
            else self._q.copy()
        )

    def _clamp_origin(self) -> np.ndarray:
        """The simulated arm's true position."""
        return self._q

    def _execute(self, position: tuple[float, ...], dt: float) -> int:
        """Track ``position`` from the next :meth:`advance` on."""
        self._target = np.array(position)
        return self._number()

    def send_hand(self, width: float, effort: float) -> HandCommand:
        """Validate a hand command and start the fingers towards it."""
        self.require_connected()
        self.hand_command = validate_hand(width, effort)
        self._finger_target = proximal_angle(width)
        return self.hand_command

    def read_hand(self) -> np.ndarray:
        """The four finger joints [rad]: the distal ones keep the pads parallel."""
        self.require_connected()
        a = self._finger
        return np.array([a, -a, -a, a])

    def hold(self) -> None:
        """Stop where the arm is now (the watchdog's answer to silence)."""
        self.require_connected()
        self._target = self._q.copy()

    def advance(self, duration: float) -> None:
        """Simulate ``duration`` seconds of tracking at the internal rate."""
        alpha = 1.0 - np.exp(-self.dt / self.tau)
        for _ in range(max(1, round(duration / self.dt))):
            step = np.clip(
                alpha * (self._target - self._q), -self._vmax * self.dt, self._vmax * self.dt
            )
            self._q = np.clip(self._q + step, self._lower, self._upper)
            gap = alpha * (self._finger_target - self._finger)
            cap = FINGER_VELOCITY * self.dt
            self._finger += min(max(gap, -cap), cap)
            self.time += self.dt
