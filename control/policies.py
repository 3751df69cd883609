"""The policies by name, as the command line and the benchmarks choose them."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from .checkpoint import SHIPPED
from .choices import PolicyName
from .ibvs import IBVSPolicy
from .policy import LearnedPolicy, OraclePolicy
from .policy_types import Policy

POLICIES = tuple(PolicyName)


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
        ValueError: an unknown name, or networks trained on another image size.
        control.checkpoint.CheckpointError: the model folder cannot be read.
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
        raise ValueError(
            f"{model}: networks take {w}x{h} images, the loop renders "
            f"{image_size[0]}x{image_size[1]}"
        )
    return lambda goal_pose: learned
