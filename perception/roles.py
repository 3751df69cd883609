"""Which fitted object is the target: by index, nearest a pixel, the largest, or by colour."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .errors import PerceptionError
from .primitives import Fit


class TargetChoice(BaseModel):
    """How to pick the target; the rest become obstacles."""

    model_config = ConfigDict(extra="forbid")

    by: Literal["index", "pixel", "largest", "colour"] = "colour"
    index: int = Field(0, ge=0, description="by=index: position in the fitted list")
    pixel: tuple[float, float] | None = Field(None, description="by=pixel: (u, v) [px]")
    colour: tuple[int, int, int] = Field((240, 240, 240), description="by=colour: RGB")


def choose_target(
    fits: list[Fit], choice: TargetChoice, pixels: list[np.ndarray], colours: list[np.ndarray]
) -> int:
    """Index of the target among ``fits``.

    Args:
        fits: the fitted objects.
        choice: the rule.
        pixels: each object's projected centre (u, v) [px].
        colours: each object's mean RGB in the colour image.

    Raises:
        PerceptionError: no object, or an index out of range.
    """
    if not fits:
        raise PerceptionError("no object found on the table: nothing to reach")
    if choice.by == "index":
        if choice.index >= len(fits):
            raise PerceptionError(f"target index {choice.index}: only {len(fits)} objects found")
        return choice.index
    if choice.by == "largest":
        return int(np.argmax([np.prod(f.size) for f in fits]))
    if choice.by == "pixel":
        if choice.pixel is None:
            raise PerceptionError("target by pixel needs a pixel (u, v)")
        return int(np.argmin([np.hypot(*(p - choice.pixel)) for p in pixels]))
    return int(np.argmin([np.linalg.norm(c - choice.colour) for c in colours]))
