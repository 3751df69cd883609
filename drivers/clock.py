"""The driver's clock offset, measured as NTP measures it, from timestamps whose order is known.

The driver judges a command's age across two clocks, so the controller must know how far the
driver's clock is from its own. A single sample's age is no measure of that: under load a state
waits in queues, and its age then looks like an offset. Each exchange instead bounds the offset
(driver minus controller) from both sides:

- a joint state sent at driver time ``s`` and received at controller time ``r`` was sent before
  it was received, so the offset is at least ``s - r``;
- a status query sent at ``t0`` and answered at ``t1``, the driver stamping ``d`` in between,
  puts the offset within ``[d - t1, d - t0]``.

Every bound holds whatever the delays, so the offset lies in the intersection of all of them,
which narrows with each fast exchange. Only an offset that lies beyond the tolerance with its
whole interval is refused.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class ClockOffset(NamedTuple):
    """What is known of the driver's clock minus this host's [s]."""

    low: float  # -inf when nothing bounds it from below
    high: float  # +inf when nothing bounds it from above
    samples: int

    @property
    def estimate(self) -> float:
        """The middle of the interval, or its one finite bound."""
        if math.isfinite(self.low) and math.isfinite(self.high):
            return (self.low + self.high) / 2
        return self.low if math.isfinite(self.low) else self.high

    @property
    def bound(self) -> float:
        """Half the interval's width [s]: how far the estimate may be off (inf if one-sided)."""
        return (self.high - self.low) / 2

    def beyond(self, tolerance: float) -> bool:
        """Whether the whole interval lies outside +-``tolerance``: an offset for certain."""
        return self.low > tolerance or self.high < -tolerance

    def describe(self) -> str:
        """``+0.300 s (+-0.002 s, 25 samples)``: the estimate and its bound, as a person reads."""
        if not math.isfinite(self.estimate):
            return f"unknown ({self.samples} samples)"
        bound = f"+-{self.bound:.3f} s" if math.isfinite(self.bound) else "one-sided bound"
        return f"{self.estimate:+.3f} s ({bound}, {self.samples} samples)"

    def as_dict(self) -> dict:
        """For the run folder's JSON: the estimate and the interval, or None where unbounded."""

        def finite(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "offset_s": finite(self.estimate),
            "bound_s": finite(self.bound),
            "low_s": finite(self.low),
            "high_s": finite(self.high),
            "samples": self.samples,
        }


def offset_interval(
    states: list[tuple[int, int]], probes: list[tuple[int, int, int]]
) -> ClockOffset:
    """The offset interval from states (sent, received) and probes (sent, driver, answered) [ns].

    Raises:
        ValueError: the bounds contradict each other (a clock stepped while measuring).
    """
    low = max((s - r for s, r in states), default=-math.inf)
    lows = [d - t1 for t0, d, t1 in probes]
    highs = [d - t0 for t0, d, t1 in probes]
    low = max([low, *lows]) if lows else low
    high = min(highs) if highs else math.inf
    scale = 1e-9
    low_s = low * scale if math.isfinite(low) else low
    high_s = high * scale if math.isfinite(high) else high
    if low_s > high_s:
        raise ValueError(
            f"the clock bounds contradict each other ({low_s:+.3f} > {high_s:+.3f} s): "
            "a clock stepped while they were measured"
        )
    return ClockOffset(low_s, high_s, len(states) + len(probes))
