"""Policies: from the current and goal wrist images (and, for the oracle, the twin) to v_g and G.

Every policy returns v_g in the current camera frame (MuJoCo camera axes: the camera looks along
-z, image up is +y): translation [m] of the camera centre, then a rotation vector [rad]; and the
180 safety values G over :func:`twin.sphere.sphere_points` taken in that same frame. What a
policy is (:mod:`.base`), the learned one (:mod:`.learned`), the oracle (:mod:`.oracle`) and
IBVS (:mod:`.ibvs`); :func:`policy_factory` picks one by name, as the command line does.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..checkpoint import SHIPPED, CheckpointError
from ..choices import PolicyName
from .base import Policy, PolicyOutput
from .ibvs import IBVSPolicy
from .learned import LearnedPolicy
from .oracle import OraclePolicy

POLICIES = tuple(PolicyName)

__all__ = [
    "POLICIES",
    "IBVSPolicy",
    "LearnedPolicy",
    "OraclePolicy",
    "Policy",
    "PolicyOutput",
    "policy_factory",
]


def policy_factory(
    name: str,
    model: Path = SHIPPED,
    image_size: tuple[int, int] | None = None,
    device: str = "cpu",
) -> Callable[[np.ndarray], Policy]:
    """A function from the goal camera pose to a ready policy; networks load once.

    Args:
        name: one of :data:`POLICIES`.
        model: folder of the learned policy's networks.
        image_size: (width, height) the loop renders [px]; checked against the networks.
        device: where the learned policy's networks run (cpu or cuda).

    Raises:
        ValueError: an unknown name (the command line offers only these).
        control.checkpoint.CheckpointError: the model folder cannot be read, or its networks
            were trained on another image size.
    """
    if name == "oracle":
        return OraclePolicy
    if name == "ibvs":
        return IBVSPolicy
    if name != "learned":
        raise ValueError(f"--policy {name!r}: choose one of {', '.join(POLICIES)}")
    learned = LearnedPolicy.load(model, device)
    if image_size is not None and learned.image_size != tuple(image_size):
        w, h = learned.image_size
        raise CheckpointError(
            f"{model}: networks take {w}x{h} images, the loop renders "
            f"{image_size[0]}x{image_size[1]}"
        )
    return lambda goal_pose: learned
