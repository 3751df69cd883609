"""The HIRO model against the published facts (../shared/research/hiro.md) and menagerie rules."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from perception import load_scene, scene_from_dict
from twin.examples import SCENES
from twin.robot import MODEL_DIR, ROBOT_XML, SCENE_XML, joint_table
from twin.world import World

from .conftest import ROOT

# hiro.md §2 (HIRO-DAE for LARM_JOINT3 and velocities): name, lower, upper [rad], velocity [rad/s]
EXPECTED = [
    ("CHEST_JOINT0", -2.84489, 2.84489, 2.268),
    ("HEAD_JOINT0", -1.22173, 1.22173, 2.618),
    ("HEAD_JOINT1", -0.349066, 1.22173, 4.363),
    ("RARM_JOINT0", -1.53589, 1.53589, 3.002),
    ("RARM_JOINT1", -2.44346, 1.0472, 2.321),
    ("RARM_JOINT2", -2.75762, 0.0, 3.997),
    ("RARM_JOINT3", -2.87979, 1.8326, 2.618),
    ("RARM_JOINT4", -1.74533, 1.74533, 4.363),
    ("RARM_JOINT5", -2.84489, 2.84489, 5.236),
    ("LARM_JOINT0", -1.53589, 1.53589, 3.002),
    ("LARM_JOINT1", -2.44346, 1.0472, 2.321),
    ("LARM_JOINT2", -2.75762, 0.0, 3.997),
    ("LARM_JOINT3", -2.87979, 1.8326, 2.618),
    ("LARM_JOINT4", -1.74533, 1.74533, 4.363),
    ("LARM_JOINT5", -2.84489, 2.84489, 5.236),
] + [(f"LHAND_JOINT{i}", -0.523599, 0.523599, 2.0) for i in range(4)]

INIT_LARM_DEG = [0.6, 0.0, -100.0, -15.2, 9.4, -3.2]


@pytest.fixture(scope="module")
def robot() -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    return m, mujoco.MjData(m)


def test_joint_names_order_and_limits_match_hiro_tables() -> None:
    """Joints come in hrpsys order with hiro.md's position and velocity limits."""
    t = joint_table()
    assert t.names == tuple(e[0] for e in EXPECTED)
    np.testing.assert_allclose(t.lower, [e[1] for e in EXPECTED], atol=1e-9)
    np.testing.assert_allclose(t.upper, [e[2] for e in EXPECTED], atol=1e-9)
    np.testing.assert_allclose(t.velocity, [e[3] for e in EXPECTED], atol=1e-9)


def test_link_masses_match_vrml(robot) -> None:
    """Arm link masses are Kawada's (hiro.md §3); the arm totals about 4.98 kg."""
    m, _ = robot
    masses = [m.body(f"LARM_JOINT{i}_Link").mass[0] for i in range(6)]
    np.testing.assert_allclose(
        masses, [1.32626, 1.14898, 0.577518, 0.457418, 0.418434, 1.05156], atol=1e-6
    )
    assert sum(masses) == pytest.approx(4.98, abs=0.01)


def test_home_keyframe_is_the_init_pose() -> None:
    """The home keyframe holds goInitial's left-arm angles."""
    t = joint_table()
    larm = t.home[t.index(tuple(f"LARM_JOINT{i}" for i in range(6)))]
    np.testing.assert_allclose(np.degrees(larm), INIT_LARM_DEG, atol=1e-4)


@pytest.mark.parametrize(
    ("pose", "j5", "hand_dir"),
    [
        ("zero", (-0.077, 0.088, -0.210), (-1.0, 0.0, 0.0)),
        ("init", (0.326, 0.182, 0.068), (0.002, 0.0, -1.0)),
    ],
)
def test_forward_kinematics_matches_check_values(robot, pose, j5, hand_dir) -> None:
    """LARM J5 origin within 2 mm and hand direction of hiro.md §7's FK check table."""
    m, d = robot
    d.qpos[:] = 0.0 if pose == "zero" else joint_table().home
    mujoco.mj_kinematics(m, d)
    b = m.body("LARM_JOINT5_Link").id
    assert np.linalg.norm(d.xpos[b] - j5) < 0.002
    np.testing.assert_allclose(-d.xmat[b].reshape(3, 3)[:, 0], hand_dir, atol=2e-3)


def test_wrist_camera_intrinsics_are_vga(robot) -> None:
    """The wrist camera is 640x480 with fx = fy from its vertical field of view."""
    from twin.camera import intrinsics

    m, _ = robot
    cid = m.camera("wrist_cam").id
    assert tuple(m.cam_resolution[cid]) == (640, 480)
    k = intrinsics(m, cid, 640, 480)
    assert k.fx == pytest.approx(240 / np.tan(np.radians(22.5)))
    assert (k.cx, k.cy) == (319.5, 239.5)


def _scenes() -> list[tuple[str, mujoco.MjModel]]:
    models = [
        ("robot.xml", mujoco.MjModel.from_xml_path(str(ROBOT_XML))),
        ("scene.xml", mujoco.MjModel.from_xml_path(str(SCENE_XML))),
    ]
    for path in sorted(SCENES.glob("*.json")):
        models.append((str(path.relative_to(ROOT)), World(load_scene(path)).model))
    return models


def test_every_scene_compiles_and_steps_without_warnings() -> None:
    """Menagerie's model test: 0.1 s of stepping under noisy control raises no warning."""
    rng = np.random.default_rng(0)
    scenes = _scenes()
    assert len(scenes) >= 4
    for name, m in scenes:
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        lo, hi = m.actuator_ctrlrange.T
        for _ in range(int(0.1 / m.opt.timestep)):
            d.ctrl[:] = np.clip(d.ctrl + rng.normal(0, 0.01, m.nu), lo, hi)
            mujoco.mj_step(m, d)
        warnings = {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(d.warning)}
        assert not any(warnings.values()), f"{name}: {warnings}"
        assert np.all(np.isfinite(d.qpos)), name


def test_home_pose_is_collision_free(example_scene_dict) -> None:
    """At home the robot touches neither itself nor the example table scene."""
    world = World(scene_from_dict(example_scene_dict))
    assert world.data.ncon == 0, [
        (world.model.geom(c.geom1).name, world.model.geom(c.geom2).name)
        for c in world.data.contact[: world.data.ncon]
    ]


def test_model_folder_follows_menagerie_layout() -> None:
    """README, LICENSE, robot.xml and scene.xml exist; 2-space indent; sections in order."""
    for f in ("README.md", "LICENSE", "robot.xml", "scene.xml"):
        assert (MODEL_DIR / f).is_file(), f
    for xml in (ROBOT_XML, SCENE_XML):
        for i, line in enumerate(xml.read_text().splitlines(), 1):
            indent = len(line) - len(line.lstrip(" "))
            assert "\t" not in line and indent % 2 == 0, f"{xml.name}:{i}"
    order = [
        "compiler",
        "option",
        "statistic",
        "visual",
        "default",
        "asset",
        "worldbody",
        "contact",
        "actuator",
        "custom",
        "keyframe",
    ]
    tags = [el.tag for el in ET.parse(ROBOT_XML).getroot()]
    assert tags == [t for t in order if t in tags], tags


def test_every_element_is_named_and_geoms_are_classed() -> None:
    """Joints, actuators, sites, cameras and geoms have names; visual and collision are split."""
    m = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    for kind, count in (
        ("joint", m.njnt),
        ("actuator", m.nu),
        ("site", m.nsite),
        ("camera", m.ncam),
        ("geom", m.ngeom),
    ):
        names = [getattr(m, kind)(i).name for i in range(count)]
        assert all(names), f"unnamed {kind}"
    assert m.key("home") is not None
    for g in range(m.ngeom):
        name = m.geom(g).name
        if m.geom_group[g] == 2:
            assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0, name
        else:
            assert m.geom_group[g] == 3 and re.search("collision$", name), name
