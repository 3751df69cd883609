"""What every policy is: a step's proposal (v_g and G) and the one method the loop calls.

Kept apart from the policies themselves so that each policy module (the oracle and learned
ones, IBVS) and the servo loop import these types without importing one another.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np

from twin.world import World


class PolicyOutput(NamedTuple):
    """What a policy proposes for one step.

    G is computed when called, from this step's image and twin: the loop asks for it only
    where eq. (2) applies (:meth:`control.servo.ServoLoop.mediated`), so a step with no
    obstacle within the hand's reach does not run CNN_avoid.
    """

    v_g: np.ndarray  # (6,) [m, rad], current camera frame
    safety: Callable[[], np.ndarray]  # () -> (N,) G_n in [0, 1]


class Policy(Protocol):
    """Anything that maps images (and the twin's state) to a motion and a safety map."""

    name: str

    def act(self, current: np.ndarray, goal: np.ndarray, world: World) -> PolicyOutput:
        """Propose v_g and G for the current step."""
        ...
