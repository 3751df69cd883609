"""Perception: from RGBD frames to the scene description the twin spawns.

This package imports none of the others (the import rule: docs/architecture.md).
"""

from .errors import PerceptionError, SceneError
from .scene import CameraInfo, Scene, SceneObject, Table, load_scene, scene_from_dict

__all__ = [
    "CameraInfo",
    "PerceptionError",
    "Scene",
    "SceneError",
    "SceneObject",
    "Table",
    "load_scene",
    "scene_from_dict",
]
