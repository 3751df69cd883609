"""Motion mediation, eq. (2)-(3): steer CNN_approach's motion away from what CNN_avoid sees.

Each measuring point stands for the patch of directions nearest to it (its Voronoi cell on the
sphere) and that patch shares its safety value G_n. Eq. (2) takes, among the points with
G_n < t_g, the one maximising g_n . v_g,xyz; read over the patches, the best safe direction is
v_g's own whenever its patch is safe, so with no obstacle v_g passes unchanged, and otherwise
the direction becomes g_max. |v_g,xyz| and the rotation are always kept. Eq. (3) raises t_g by
epsilon whenever the direction taken points away from the goal (v_g,xyz . g_max <= 0), which
frees a deadlock at the cost of a little safety margin.

With no safe point at all the translation stops for this step (only the rotation is kept) and
t_g rises by epsilon, the same relaxation eq. (3) applies.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Mediation(NamedTuple):
    """The mediated motion and the threshold for the next step."""

    v: np.ndarray  # (6,) translation [m] then rotation [rad], the frame of v_g
    point: int  # index of the measuring point whose direction was taken; -1: v_g's own / none
    threshold: float  # t_g for the next step
    blocked: bool  # no safe direction: translation zeroed


def mediate(
    v_g: np.ndarray, safety: np.ndarray, points: np.ndarray, threshold: float, epsilon: float
) -> Mediation:
    """Combine v_g (CNN_approach) with the safety map G (CNN_avoid) by eq. (2)-(3).

    Args:
        v_g: (6,) desired pose change, translation [m] then rotation [rad].
        safety: (N,) collision-safety values G_n in [0, 1]; lower is safer.
        points: (N, 3) unit measuring points g_n, in the same frame as v_g.
        threshold: t_g of this step.
        epsilon: increase of t_g when the direction taken points away from the goal.
    """
    v_g = np.asarray(v_g, dtype=float)
    v_xyz = v_g[:3]
    speed = float(np.linalg.norm(v_xyz))
    if speed == 0.0:
        return Mediation(v_g.copy(), -1, threshold, False)
    safe = safety < threshold
    cos = points @ (v_xyz / speed)
    if safe[int(np.argmax(cos))]:
        return Mediation(v_g.copy(), -1, threshold, False)
    if not safe.any():
        return Mediation(np.concatenate([np.zeros(3), v_g[3:]]), -1, threshold + epsilon, True)
    k = int(np.flatnonzero(safe)[np.argmax(cos[safe])])
    next_threshold = threshold + epsilon if cos[k] <= 0.0 else threshold
    return Mediation(np.concatenate([speed * points[k], v_g[3:]]), k, next_threshold, False)
