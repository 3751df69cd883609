"""The objects stage on scanned shapes: what it finds, fits or boxes, against how they were made."""

from __future__ import annotations

import numpy as np
import pytest

import perception.objects as objects
from perception.objects import MAX_HEIGHT, fit_objects

from .test_perception import _box_surface

CAMERA = np.array([0.0, -0.5, 0.6])
FOCAL = 600.0


def _table(points: np.ndarray, half: float = 0.3) -> np.ndarray:
    """The table's points at z = 0 the camera sees: none under what stands on it."""
    g = np.arange(-half, half + 1e-9, 0.004)
    table = np.column_stack([*(c.ravel() for c in np.meshgrid(g, g)), np.zeros(g.size**2)])
    low = points[points[:, 2] < 0.02, :2]
    lo, hi = low.min(axis=0) - 0.002, low.max(axis=0) + 0.002
    return table[~np.all((table[:, :2] > lo) & (table[:, :2] < hi), axis=1)]


def _fit(points: np.ndarray, monkeypatch) -> tuple[list, list]:
    """fit_objects on a 0.6 m table at z = 0, and the ICPs it ran (their footprints' kinds)."""
    runs: list = []
    real = objects.best

    def counted(obj, footprints, *args):
        runs.append(tuple(footprints))
        return real(obj, footprints, *args)

    monkeypatch.setattr(objects, "best", counted)
    fits = fit_objects(points, _table(points), 0.0, (0.0, 0.0), (0.6, 0.6), 0.0, CAMERA, FOCAL)
    return fits, runs


def test_a_post_taller_than_the_ceiling_is_one_obstacle_up_to_it(monkeypatch) -> None:
    """A 40 cm post is cut at 35 cm: no template of the seen height fits it, so none is tried.

    It becomes the box around its points from the table to the cut, not a fitted primitive.
    """
    post = _box_surface((-0.02, -0.02, 0.0), (0.02, 0.02, 0.40))
    fits, runs = _fit(post, monkeypatch)
    assert runs == []
    (f,) = fits
    assert f.confidence == 0.0
    assert f.center[2] - f.size[2] / 2 == pytest.approx(0.0)
    assert MAX_HEIGHT - 0.01 < f.center[2] + f.size[2] / 2 < MAX_HEIGHT
    assert sorted(f.size[:2]) == pytest.approx([0.04, 0.04], abs=2e-3)
