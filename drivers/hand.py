"""HIRO's left hand as the drivers see it: a width command, its limits and the finger angles.

HIRO's hand has two fingers of a proximal (41.9 mm) and a distal (19 mm) link on four servo
joints. Its controller takes a width in millimetres (hironx's ``setHandWidth``, 0 to 115.8 mm;
``HandOpen`` is 100 mm, ``HandClose`` 0 mm) and an effort in percent of the servos' torque
(1 to 100 %). Like hironx, the distal joints turn against the proximal ones so the finger pads
stay parallel to the hand.

Width here is the gap between the pads: the proximal joints sit 33 mm either side of the hand's
axis and each pad is 7 mm thick, so ``width = 2 (33 + 41.9 sin θ - 7) mm`` for the proximal
angle θ. The joints' ±30° range gives a stroke of 10.1 to 93.9 mm; a width outside the stroke
but inside the command range drives the fingers to their stop (closing on nothing, or fully
open), as the real hand does.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .errors import CommandRejected

HAND_JOINTS = ("LHAND_JOINT0", "LHAND_JOINT1", "LHAND_JOINT2", "LHAND_JOINT3")
PROXIMAL = 0.0419  # [m]
DISTAL = 0.019  # [m]
FINGER_OFFSET = 0.033  # proximal joint from the hand's axis [m]
PAD = 0.007  # half the finger's thickness [m]
JOINT_RANGE = 0.523599  # ±30° [rad]
#: hironx's setHandWidth accepts 0 to 2 (41.9 + 19 - 3) mm.
WIDTH_RANGE = (0.0, 0.1158)  # [m]
EFFORT_RANGE = (1.0, 100.0)  # [%]
HAND_OPEN = 0.100  # [m]
HAND_CLOSE = 0.0  # [m]
#: Finger joint speed [rad/s] (not published for HIRO; the twin's model assumes the same).
FINGER_VELOCITY = 2.0


class HandCommand(NamedTuple):
    """A validated hand command."""

    width: float  # [m], inside WIDTH_RANGE
    effort: float  # [%], inside EFFORT_RANGE


def validate_hand(width: float, effort: float) -> HandCommand:
    """Refuse a width or effort that is not finite or outside what the hand takes.

    Raises:
        CommandRejected: naming the field and its range.
    """
    lo, hi = WIDTH_RANGE
    if not (math.isfinite(width) and lo <= width <= hi):
        raise CommandRejected(
            f"hand width {width * 1000:.1f} mm: outside {lo * 1000:.0f}-{hi * 1000:.1f} mm"
        )
    lo, hi = EFFORT_RANGE
    if not (math.isfinite(effort) and lo <= effort <= hi):
        raise CommandRejected(f"hand effort {effort} %: outside {lo:.0f}-{hi:.0f} %")
    return HandCommand(float(width), float(effort))


def proximal_angle(width: float) -> float:
    """The proximal angle θ [rad] that opens the pads ``width`` [m] apart, at the stops outside."""
    s = (width / 2 - FINGER_OFFSET + PAD) / PROXIMAL
    return min(max(math.asin(min(max(s, -1.0), 1.0)), -JOINT_RANGE), JOINT_RANGE)


def finger_angles(width: float) -> tuple[float, float, float, float]:
    """The four finger joints [rad] for a pad gap of ``width`` [m], in HAND_JOINTS order."""
    a = proximal_angle(width)
    return (a, -a, -a, a)


def width_of(proximal: float) -> float:
    """The pad gap [m] at proximal angle ``proximal`` [rad]."""
    return 2.0 * (FINGER_OFFSET + PROXIMAL * math.sin(proximal) - PAD)


#: The gap the fingers can actually make [m]: 10.1 to 93.9 mm.
STROKE = (width_of(-JOINT_RANGE), width_of(JOINT_RANGE))
