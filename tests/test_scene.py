"""scene.json validation: impossible scenes are refused with the field and the value."""

from __future__ import annotations

import copy

import pytest

from perception import SceneError, scene_from_dict
from twin.errors import SceneRejected, UnreachableError
from twin.goal import goal_pose
from twin.world import World


def _edit(base: dict, **changes) -> dict:
    scene = copy.deepcopy(base)
    for path, value in changes.items():
        *keys, last = path.split("__")
        node = scene
        for k in keys:
            node = node[int(k)] if k.isdigit() else node[k]
        if value is None:
            del node[int(last) if last.isdigit() else last]
        else:
            node[int(last) if last.isdigit() else last] = value
    return scene


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"objects__0__colour": "red"}, r"objects\[0\]\.colour: unknown field"),
        (
            {"objects__0__size": [0.05, -0.02, 0.04]},
            r"objects\[0\]\.size\[1\] = -0.02: Input should be greater than 0",
        ),
        ({"objects__1__radius": 0.0}, r"objects\[1\]\.radius = 0\.0"),
        ({"objects__0__kind": "sphere"}, r"objects\[0\]\.kind = \"sphere\""),
        ({"objects__1__role": "target"}, r"exactly one object must have role 'target'"),
        ({"objects__1__id": "target"}, r"ids must be unique, repeated: \['target'\]"),
        ({"objects__0__size": None}, r"objects\[0\]: a box needs 'size'"),
        (
            {"objects__0__quaternion": [0.7071068, 0.7071068, 0, 0]},
            r"objects\[0\]\.quaternion = .*must stand upright.*tilts it 90\.0 deg",
        ),
        ({"objects__0__quaternion": [0, 0, 0, 0]}, r"non-zero quaternion"),
        ({"table__size": [0.5, -1.0]}, r"table\.size\[1\] = -1\.0"),
    ],
)
def test_schema_errors_name_field_and_value(example_scene_dict, changes, message) -> None:
    """Each malformed field gives one line with its path and value."""
    with pytest.raises(SceneError, match=message) as info:
        scene_from_dict(_edit(example_scene_dict, **changes), "scene.json")
    assert "\n" not in str(info.value) and str(info.value).startswith("scene.json")


def test_normalised_scene_round_trips(example_scene_dict) -> None:
    """to_json writes unit quaternions and reads back to the same scene."""
    import json

    scene = scene_from_dict(_edit(example_scene_dict, objects__0__quaternion=[2.0, 0, 0, 0]))
    again = scene_from_dict(json.loads(scene.to_json()))
    assert again == scene and again.objects[0].quaternion == (1.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"objects__0__position": [0.33, 0.18, -0.115]},
            r"objects\[0\] \(target\)\.position\[2\] = -0\.1150: .* 15\.0 mm below the table top",
        ),
        ({"objects__0__position": [0.33, 0.18, -0.09]}, r"floats 10\.0 mm above the table"),
        ({"objects__0__position": [0.9, 0.18, -0.10]}, r"not over the table"),
        (
            {"objects__1__position": [0.34, 0.15, -0.06]},
            r"objects\[0\] \(target\) and objects\[1\] \(obstacle_0\) interpenetrate by \d+\.\d mm",
        ),
    ],
)
def test_physically_impossible_scenes_are_rejected(example_scene_dict, changes, message) -> None:
    """Objects below or above the table, off it, or inside each other are refused."""
    scene = scene_from_dict(_edit(example_scene_dict, **changes))
    with pytest.raises(SceneRejected, match=message):
        World(scene)


def test_touching_objects_are_accepted(example_scene_dict) -> None:
    """Objects that touch without overlapping are a valid scene (the gap is really ~0)."""
    import math

    import mujoco

    # the cylinder (r 30 mm) against the middle of the target's long face (box 50x100, yaw 15 deg)
    yaw, reach = math.radians(15), 0.025 + 0.03
    xy = [0.33 + reach * math.cos(yaw), 0.18 + reach * math.sin(yaw)]
    world = World(scene_from_dict(_edit(example_scene_dict, objects__1__position=[*xy, -0.06])))
    g = world.object_geoms
    gap = mujoco.mj_geomDistance(world.model, world.data, g["target"], g["obstacle_0"], 0.1, None)
    assert abs(gap) < 5e-4


def test_target_out_of_reach_is_reported(example_scene_dict) -> None:
    """A target the left arm cannot reach above is refused, naming the object."""
    far = _edit(
        example_scene_dict,
        table__center=[0.9, 0.1],
        objects__0__position=[1.0, 0.18, -0.10],
        objects__1__position=[0.9, 0.0, -0.06],
    )
    world = World(scene_from_dict(far))
    from twin.kinematics import ArmKinematics

    with pytest.raises(UnreachableError, match=r"objects\[0\] \(target\) at position \[1\.0"):
        goal_pose(world, ArmKinematics())
