"""The choices the control commands offer, as Enums typer validates (no heavy imports here)."""

from __future__ import annotations

from enum import StrEnum


class PolicyName(StrEnum):
    """Where v_g and G come from."""

    learned = "learned"  # the networks
    oracle = "oracle"  # the twin's ground truth
    ibvs = "ibvs"  # image-based visual servoing on the cross's corners


class Task(StrEnum):
    """What an evaluation session does: servo to the pre-grasp pose, or the whole pick."""

    servo = "servo"
    pick = "pick"


class Precision(StrEnum):
    """The arithmetic of a training step (weights and validation are float32 either way)."""

    float32 = "float32"
    bfloat16 = "bfloat16"  # autocast: about 2x the speed on a CPU with bfloat16 units
    auto = "auto"  # bfloat16 where the device has bfloat16 units, else float32


class Device(StrEnum):
    """Where training steps and the servo's networks run."""

    cpu = "cpu"
    cuda = "cuda"
