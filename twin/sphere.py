"""Near-uniform measuring points on the unit sphere (paper §4.2, §6.3: 180 of them).

The paper used the GSS generator (Yamaji 2001), which spaces points along a generalised spiral.
This is the golden-angle spiral (the "Fibonacci lattice"): heights evenly spaced, azimuth advancing
by the golden angle. For 180 points its smallest nearest-neighbour angle is 0.92 of the mean,
where the Rakhmanov-Saff-Zhou spiral with points at the poles gives 0.58. CNN_avoid's outputs and
the mediation of eq. (2) index the same points, so both take them from here.
"""

from __future__ import annotations

from functools import cache

import numpy as np

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))  # [rad]


@cache
def sphere_points(n: int = 180) -> np.ndarray:
    """(n, 3) unit vectors, from near the north pole to near the south pole (read-only)."""
    if n < 2:
        raise ValueError(f"need at least 2 points, got {n}")
    k = np.arange(n)
    z = 1.0 - 2.0 * (k + 0.5) / n
    r = np.sqrt(1.0 - z * z)
    phi = k * GOLDEN_ANGLE
    pts = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    pts.setflags(write=False)
    return pts
