"""The safety clamp every driver applies to every command: one pure function.

It trusts nothing upstream: names and count must match the driver's joints, values must be
finite, and the target is clamped to the driver's own position limits and to what the velocity
caps allow in ``dt`` from the measured position, which must be finite too (a NaN there would
let any target through). What was clipped is reported, never silently applied.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from .errors import CommandRejected
from .limits import JointLimit


class Clamped(NamedTuple):
    """The command as it will be executed, and which joints were clipped."""

    position: tuple[float, ...]  # [rad]
    clipped: tuple[str, ...]


def validate_command(
    names: Sequence[str], target: Sequence[float], limits: Sequence[JointLimit]
) -> None:
    """Refuse a command whose joints are not the driver's, in order, or whose values are not finite.

    Raises:
        CommandRejected: naming what is wrong.
    """
    expected = tuple(j.name for j in limits)
    if tuple(names) != expected:
        raise CommandRejected(f"joint names {list(names)} do not match {list(expected)}")
    if len(target) != len(expected):
        raise CommandRejected(f"{len(target)} positions for {len(expected)} joints")
    bad = [n for n, v in zip(names, target, strict=True) if not math.isfinite(v)]
    if bad:
        raise CommandRejected(f"non-finite position for {', '.join(bad)}")


def clamp_command(
    names: Sequence[str],
    target: Sequence[float],
    current: Sequence[float],
    limits: Sequence[JointLimit],
    dt: float,
) -> Clamped:
    """Validate and clamp one position command.

    Args:
        names: joint names of the command, in order.
        target: commanded positions [rad].
        current: measured positions in the limits' order [rad].
        limits: the driver's own limits.
        dt: time the command has to be reached in [s]; bounds the step by the velocity caps.

    Raises:
        CommandRejected: wrong names or count, a non-finite value, or a measured position that
            is not finite (no step from it can be bounded).
    """
    validate_command(names, target, limits)
    unknown = [j.name for j, now in zip(limits, current, strict=True) if not math.isfinite(now)]
    if unknown:
        raise CommandRejected(
            f"measured position of {', '.join(unknown)} is not finite: no step can be bounded"
        )
    out, clipped = [], []
    for j, goal, now in zip(limits, target, current, strict=True):
        step = j.velocity * dt
        value = min(max(goal, j.lower, now - step), j.upper, now + step)
        if abs(value - goal) > 1e-12:
            clipped.append(j.name)
        out.append(value)
    return Clamped(tuple(out), tuple(clipped))
