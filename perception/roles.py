"""Which fitted object is the target: by index, nearest a pixel, the largest, or by colour.

The target is one the hand can take where there is one: a primitive registered to its points
(an envelope says only where something is, not its shape), no wider across its short side
than the fingers pass down (GRASP_WIDTH). The rest become obstacles.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .errors import PerceptionError
from .primitives import Fit

#: The widest target HIRO's hand takes across [m]. Fully open its pads are 93.9 mm apart
#: (drivers.hand's stroke), but as the fingers reach down an object's sides their proximal
#: links close in on its top edge: in the twin's hand, the final approach passes a 68 mm wide
#: box or can 120 mm tall and touches a 69 mm one (control.grasp.plan_grasp).
GRASP_WIDTH = 0.068


class TargetChoice(BaseModel):
    """How to pick the target; the rest become obstacles."""

    model_config = ConfigDict(extra="forbid")

    by: Literal["index", "pixel", "largest", "colour"] = "colour"
    index: int = Field(0, ge=0, description="by=index: position in the fitted list")
    pixel: tuple[float, float] | None = Field(None, description="by=pixel: (u, v) [px]")
    colour: tuple[int, int, int] = Field((240, 240, 240), description="by=colour: RGB")
    max_width: float = Field(
        GRASP_WIDTH,
        gt=0,
        description="widest grasp (a box's short side, a cylinder's diameter) of a target [m]",
    )


def refusal(
    kind: str, size: tuple[float, float, float], made: str | None, max_width: float
) -> str | None:
    """Why the hand cannot take an object (a fit, or a scene's object), or None when it can.

    Args:
        kind: box | cylinder.
        size: its extents [m]; it is grasped across the short side of its footprint.
        made: "envelope" when no primitive fitted it; "primitive" or None otherwise.
        max_width: the widest grasp the hand takes [m].
    """
    if made == "envelope":
        return "an envelope (no box or cylinder fitted its points)"
    width = float(min(size[0], size[1]))
    if width > max_width:
        return (
            f"{kind} {width * 1000:.1f} mm across, wider than the {max_width * 1000:.1f} mm "
            "the open hand takes"
        )
    return None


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

    An index names its object whatever it is. The other rules choose among the objects the
    hand can take, and among all of them when it can take none (the caller says why, and the
    goal refuses it).
    """
    if not fits:
        raise PerceptionError("no object found on the table: nothing to reach")
    if choice.by == "index":
        if choice.index >= len(fits):
            raise PerceptionError(f"target index {choice.index}: only {len(fits)} objects found")
        return choice.index
    ok = [
        i for i, f in enumerate(fits) if refusal(f.kind, f.size, f.made, choice.max_width) is None
    ]
    ok = ok or list(range(len(fits)))
    if choice.by == "largest":
        return max(ok, key=lambda i: float(np.prod(fits[i].size)))
    if choice.by == "pixel":
        if choice.pixel is None:
            raise PerceptionError("target by pixel needs a pixel (u, v)")
        return min(ok, key=lambda i: float(np.hypot(*(pixels[i] - choice.pixel))))
    distance = [float(np.linalg.norm(c - choice.colour)) for c in colours]
    return min(ok, key=lambda i: distance[i] if np.isfinite(distance[i]) else np.inf)
