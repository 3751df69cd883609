"""The wrist camera's images agree with its pinhole model: depth and projection."""

from __future__ import annotations

import numpy as np
import pytest

from perception import scene_from_dict
from twin.camera import CameraRenderer, project
from twin.errors import OptionError
from twin.goal import look_down_pose
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.robot import CAMERA_NAME
from twin.world import World

TABLE_TOP = -0.12


def _scene(target_xy: tuple[float, float]) -> World:
    return World(
        scene_from_dict(
            {
                "table": {"height": TABLE_TOP, "center": [0.4, 0.1], "size": [0.5, 0.8]},
                "objects": [
                    {
                        "id": "t",
                        "kind": "box",
                        "role": "target",
                        "size": [0.05, 0.1, 0.04],
                        "position": [*target_xy, TABLE_TOP + 0.02],
                        "quaternion": [0.9848078, 0, 0, 0.1736482],
                    }
                ],
            }
        )
    )


def _place_camera(world: World, kin: ArmKinematics, pose: np.ndarray) -> None:
    world.set_arm(solve_ik(kin, pose, seeds=[world.arm_q]).q)
    np.testing.assert_allclose(world.camera_pose(), pose, atol=1e-5)


def test_depth_of_table_seen_straight_down_is_the_true_distance(arm_kinematics) -> None:
    """Every pixel that sees the table reads camera height minus table height within 1 mm."""
    world = _scene((0.42, 0.28))  # target out of the picture
    cam_z = TABLE_TOP + 0.20
    _place_camera(world, arm_kinematics, look_down_pose(np.array([0.30, 0.05, cam_z]), -1.2))
    with CameraRenderer(world.model, CAMERA_NAME, 640, 480) as cam:
        depth = cam.depth(world.data)
    assert depth.shape == (480, 640)
    err = np.abs(depth - (cam_z - TABLE_TOP))
    assert err.max() < 1e-3, f"max depth error {err.max() * 1000:.2f} mm"


@pytest.mark.parametrize("size", [(640, 480), (320, 240)])
def test_red_cross_centre_projects_where_intrinsics_say(arm_kinematics, size) -> None:
    """The red cross's pixel centroid is the projected top-face centre, within 1 px."""
    target_xy = (0.33, 0.18)
    world = _scene(target_xy)
    top = np.array([*target_xy, TABLE_TOP + 0.04 + 0.0005])
    pose = look_down_pose(top + (0.02, -0.015, 0.13), -1.2)
    _place_camera(world, arm_kinematics, pose)
    with CameraRenderer(world.model, CAMERA_NAME, *size) as cam:
        rgb = cam.rgb(world.data).astype(int)
        expected = project(top, world.camera_pose(), cam.intrinsics)[0]
    red = (rgb[..., 0] > 150) & (rgb[..., 1] < 100) & (rgb[..., 2] < 100)
    assert red.sum() > 100
    v, u = np.nonzero(red)
    assert abs(u.mean() - expected[0]) < 1.0 and abs(v.mean() - expected[1]) < 1.0
    # the offset must really move the cross off the image centre for the test to mean much
    assert (
        np.hypot(expected[0] - (size[0] - 1) / 2, expected[1] - (size[1] - 1) / 2)
        > 20 * size[0] / 640
    )


def test_renderer_refuses_a_size_above_the_buffer(example_scene) -> None:
    """A frame larger than the offscreen buffer is a clear error, not a cropped image."""
    world = World(example_scene)
    with pytest.raises(OptionError, match="exceeds the offscreen buffer"):
        CameraRenderer(world.model, CAMERA_NAME, 1280, 960)


def test_renderers_share_the_threads_context_and_draw_as_mujocos_own(example_scene) -> None:
    """Colour and depth equal a plain mujoco.Renderer's; closing one renderer leaves the other."""
    import mujoco

    world = World(example_scene)
    with mujoco.Renderer(world.model, 96, 128) as plain:
        plain.update_scene(world.data, camera=CAMERA_NAME)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            plain.scene.flags[flag] = False
        rgb = plain.render()
        plain.enable_depth_rendering()
        depth = plain.render()
    first = CameraRenderer(world.model, CAMERA_NAME, 128, 96)
    with CameraRenderer(World(example_scene).model, CAMERA_NAME, 128, 96) as second:
        assert first._renderer._gl_context is second._renderer._gl_context
        np.testing.assert_array_equal(second.rgb(world.data), rgb)
    np.testing.assert_array_equal(first.rgb(world.data), rgb)
    np.testing.assert_array_equal(first.depth(world.data), depth)
    assert rgb.std() > 10 and np.ptp(depth) > 0.01  # a real picture, not a blank buffer
    first.close()
    with CameraRenderer(world.model, CAMERA_NAME, 128, 96) as third:
        np.testing.assert_array_equal(third.rgb(world.data), rgb)
