"""Shared fixtures: heavy models load once per session."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from perception import Scene, scene_from_dict  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_SCENE = ROOT / "fixtures" / "scenes" / "example" / "scene.json"


@pytest.fixture(scope="session")
def example_scene_dict() -> dict:
    return json.loads(EXAMPLE_SCENE.read_text())


@pytest.fixture(scope="session")
def example_scene(example_scene_dict: dict) -> Scene:
    return scene_from_dict(example_scene_dict)


@pytest.fixture(scope="session")
def arm_kinematics():
    from twin.kinematics import ArmKinematics

    return ArmKinematics()
