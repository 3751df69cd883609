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


#: The longest a one-point command may take [s]: a streamed setpoint is a step of a few servo
#: periods. A longer one would stretch the watchdog's "no command" window with it.
MAX_STEP_S = 0.5
#: The longest trajectory accepted [s].
MAX_TRAJECTORY_S = 60.0
#: How far the first point of a trajectory may lie beyond what the velocity caps reach from
#: the arm's setpoint in its time [rad] (MoveIt's default start-state tolerance).
START_TOLERANCE = 0.01


def check_step_time(time_from_start: float) -> None:
    """Refuse a one-point command whose time is negative, not finite or over MAX_STEP_S.

    Raises:
        CommandRejected: naming the time.
    """
    if not 0.0 <= time_from_start <= MAX_STEP_S:
        raise CommandRejected(
            f"time_from_start {time_from_start:g} s outside 0-{MAX_STEP_S:g} s for one point"
        )


def check_trajectory(
    names: Sequence[str],
    points: Sequence[tuple[Sequence[float], float]],
    limits: Sequence[JointLimit],
) -> None:
    """Refuse a multi-point trajectory unless every point is one the arm can follow.

    Each point is the driver's joints with finite values inside the position limits (a
    trajectory is followed as given, never clipped into another path); times strictly increase
    from above zero up to MAX_TRAJECTORY_S; between consecutive points no joint moves faster
    than its velocity cap. The first point's reach from the arm is :func:`check_start`'s.

    Raises:
        CommandRejected: the first bad point and why; one bad point rejects the whole trajectory.
    """
    previous: tuple[Sequence[float], float] | None = None
    for k, (position, t) in enumerate(points):
        try:
            validate_command(names, position, limits)
        except CommandRejected as err:
            raise CommandRejected(f"point {k}: {err}") from None
        if not (math.isfinite(t) and 0.0 <= t <= MAX_TRAJECTORY_S):
            raise CommandRejected(
                f"point {k}: time_from_start {t:g} s outside 0-{MAX_TRAJECTORY_S:g} s"
            )
        outside = [
            j.name for j, v in zip(limits, position, strict=True) if not j.lower <= v <= j.upper
        ]
        if outside:
            raise CommandRejected(f"point {k}: {', '.join(outside)} outside the position limits")
        if previous is not None:
            before, t0 = previous
            if t <= t0:
                raise CommandRejected(f"point {k}: time_from_start {t:g} s not after {t0:g} s")
            fast = [
                f"{j.name} {abs(b - a) / (t - t0):.2f} > {j.velocity:.2f} rad/s"
                for j, a, b in zip(limits, before, position, strict=True)
                if abs(b - a) > j.velocity * (t - t0) * (1 + 1e-9)
            ]
            if fast:
                raise CommandRejected(f"point {k}: over the velocity cap: {', '.join(fast)}")
        previous = (position, t)


def check_start(
    first: Sequence[float],
    time_from_start: float,
    current: Sequence[float],
    limits: Sequence[JointLimit],
) -> None:
    """Refuse a trajectory whose first point the arm cannot reach from ``current`` in its time.

    Raises:
        CommandRejected: naming the joints and how far they are.
    """
    far = [
        f"{j.name} {abs(goal - now):.3f} rad"
        for j, goal, now in zip(limits, first, current, strict=True)
        if abs(goal - now) > j.velocity * time_from_start + START_TOLERANCE
    ]
    if far:
        raise CommandRejected(
            f"point 0 not reachable in {time_from_start:g} s from the arm: {', '.join(far)}"
        )
