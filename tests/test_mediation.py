"""Eq. (1)-(3): the safety map, the measuring points and the mediation rule."""

from __future__ import annotations

import numpy as np
import pytest

from control.mediation import mediate
from perception import SceneObject
from twin.avoid import obstacle_elements, safety_values
from twin.sphere import sphere_points

POINTS = sphere_points()


def test_measuring_points_are_180_near_uniform_unit_vectors() -> None:
    """The smallest nearest-neighbour angle is at least 0.8 of the mean."""
    assert POINTS.shape == (180, 3)
    np.testing.assert_allclose(np.linalg.norm(POINTS, axis=1), 1.0, atol=1e-12)
    ang = np.arccos(np.clip(POINTS @ POINTS.T, -1, 1))
    np.fill_diagonal(ang, np.inf)
    nn = ang.min(axis=1)
    assert nn.min() >= 0.8 * nn.mean()


def test_obstacle_straight_ahead_peaks_ahead_and_is_zero_behind() -> None:
    """An obstacle on +x gives ~1 at the point nearest +x and 0 on the far side."""
    box = SceneObject(
        id="o", kind="box", role="obstacle", size=(0.02, 0.02, 0.02), position=(0.1, 0.0, 0.0)
    )
    g = safety_values(np.zeros((1, 3)), obstacle_elements(box), POINTS)
    ahead = int(np.argmax(POINTS @ (1, 0, 0)))
    assert g[ahead] == g.max() and g[ahead] > 0.95
    assert np.all(g[POINTS[:, 0] < -0.1] == 0.0)


def test_edge_reference_points_raise_values_near_an_obstacle() -> None:
    """A reference point on the hand's edge nearer the obstacle raises values sideways."""
    box = SceneObject(
        id="o", kind="box", role="obstacle", size=(0.02, 0.02, 0.02), position=(0.0, 0.06, 0.0)
    )
    el = obstacle_elements(box)
    centre = safety_values(np.zeros((1, 3)), el, POINTS)
    with_edge = safety_values(np.array([[0, 0, 0], [0.0, 0.05, -0.04]]), el, POINTS)
    assert np.all(with_edge >= centre)
    assert (with_edge - centre).max() > 0.3


def test_obstacle_elements_fill_the_primitive_with_10mm_cubes() -> None:
    """A 40x20x10 mm box has 4x2x1 elements; a cylinder's lie inside its radius."""
    box = SceneObject(
        id="o", kind="box", role="obstacle", size=(0.04, 0.02, 0.01), position=(0.3, 0.1, 0.0)
    )
    assert len(obstacle_elements(box)) == 8
    cyl = SceneObject(
        id="c", kind="cylinder", role="obstacle", radius=0.03, height=0.05, position=(0.3, 0.1, 0.0)
    )
    el = obstacle_elements(cyl)
    assert np.all(np.hypot(el[:, 0] - 0.3, el[:, 1] - 0.1) <= 0.03)


def test_no_obstacle_keeps_v_g() -> None:
    """With G = 0 everywhere the direction, speed and rotation of v_g pass unchanged."""
    v = np.array([0.01, -0.02, 0.005, 0.01, 0.0, -0.02])
    m = mediate(v, np.zeros(180), POINTS, 0.3, 0.02)
    np.testing.assert_array_equal(m.v, v)
    assert m.threshold == 0.3 and not m.blocked


def test_obstacle_ahead_turns_to_the_best_safe_direction() -> None:
    """A blocked straight path gives the safe point maximising g.v; speed and rotation kept."""
    v = np.array([0.02, 0.0, 0.0, 0.01, 0.02, 0.03])
    safety = np.clip(POINTS @ (1, 0, 0), 0, 1)  # everything towards +x is unsafe
    m = mediate(v, safety, POINTS, 0.3, 0.02)
    assert safety[m.point] < 0.3
    best = max(POINTS[safety < 0.3] @ (1, 0, 0))
    assert POINTS[m.point] @ (1, 0, 0) == best
    assert np.linalg.norm(m.v[:3]) == pytest.approx(np.linalg.norm(v[:3]), rel=1e-12)
    np.testing.assert_array_equal(m.v[3:], v[3:])
    assert m.threshold == 0.3  # best safe direction still has a component towards the goal


def test_threshold_rises_only_when_the_direction_points_away() -> None:
    """Eq. (3): t_g grows by epsilon when g_max . v <= 0, and stays otherwise."""
    v = np.array([0.0, 0.0, -0.02, 0, 0, 0])
    safety = np.where(POINTS[:, 2] < 0.05, 1.0, 0.0)  # only upward directions are safe
    m = mediate(v, safety, POINTS, 0.3, 0.02)
    assert POINTS[m.point] @ v[:3] <= 0 and m.threshold == 0.32
    all_blocked = mediate(v, np.ones(180), POINTS, 0.3, 0.02)
    assert all_blocked.blocked and np.all(all_blocked.v[:3] == 0) and all_blocked.threshold == 0.32
