"""The choices the twin's commands offer, as Enums typer validates (no heavy imports here)."""

from __future__ import annotations

from enum import StrEnum


class Network(StrEnum):
    """Which network a data set or a training run is for."""

    approach = "approach"  # CNN_approach: image pairs and pose differences
    avoid = "avoid"  # CNN_avoid: one image and its 180 safety values


class Preset(StrEnum):
    """Image size presets (``twin.camera.PRESETS`` holds their sizes)."""

    cpu = "cpu"
    paper = "paper"
