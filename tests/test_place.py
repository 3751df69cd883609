"""The place and the way home: checked in the twin before any motion, judged by the cell's world."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from control.place import PlaceError, held_in_hand, placed_scene
from perception import scene_from_dict
from twin.goal import goal_pose
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.world import World

from .conftest import run_control
from .test_cell import BOX, _cell, _scene


def test_a_place_pose_off_the_table_or_near_another_object_is_refused(
    example_scene_dict: dict,
) -> None:
    """The example's 50x100x40 mm box beside its 30 mm-radius cylinder at (0.36, 0.07).

    Its table spans x 0.15-0.65: at x 0.62 the box's 25 mm half-width comes within 10 mm of
    the edge. At y 0.155 its side (y 0.105) is 5 mm from the cylinder's (y 0.10); at 0.115 it
    cuts into it; at 0.175 it is 25 mm clear and stands on the table top (z -0.12 + 0.02).
    """
    scene = scene_from_dict(example_scene_dict)
    with pytest.raises(PlaceError, match=r"off the table"):
        placed_scene(scene, 0.62, 0.30, 0.0)
    with pytest.raises(PlaceError, match=r"would stand 5\.0 mm from obstacle_0 \(needs 10 mm\)"):
        placed_scene(scene, 0.36, 0.155, 0.0)
    with pytest.raises(PlaceError, match=r"inside another object"):
        placed_scene(scene, 0.36, 0.115, 0.0)
    placed = placed_scene(scene, 0.36, 0.175, np.pi / 2).target
    assert placed.position == pytest.approx((0.36, 0.175, -0.10), abs=1e-9)
    assert placed.quaternion == pytest.approx((np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)))


def test_the_held_object_rides_with_the_hand_and_touches_what_it_meets() -> None:
    """Fixed to the wrist, the held box is where Pinocchio's camera pose puts it, at every q.

    Lowered until its bottom is under the table top, its contact with the table is the
    robot's; the fingers closed on it are not a contact at all.
    """
    scene = scene_from_dict(_scene())
    world, kin = World(scene), ArmKinematics()
    q = goal_pose(world, kin).q
    held = held_in_hand(scene, kin, q, lifted=0.0)
    carrying = World(scene, held=held)
    for dq in (np.zeros(6), np.array([0.2, -0.1, 0.1, 0.3, -0.2, 0.4])):
        carrying.set_arm(q + dq)
        geom = carrying.object_geoms["target"]
        where = kin.pose(q + dq) @ held
        assert carrying.data.geom_xpos[geom] == pytest.approx(where[:3, 3], abs=1e-6)
        assert carrying.data.geom_xmat[geom].reshape(3, 3) == pytest.approx(where[:3, :3], abs=1e-6)
    for dz, touching in ((0.01, False), (-0.003, True)):  # the box on the table top at q
        pose = kin.pose(q)
        pose[2, 3] += dz
        carrying.set_arm(solve_ik(kin, pose, seeds=[q]).q)
        assert bool(carrying.robot_contacts()) == touching, dz
    hits = carrying.robot_contacts()
    assert {(r, o) for r, o, _ in hits} == {("target", "table")}
    assert max(d for r, _, d in hits if r == "target") == pytest.approx(0.003, abs=5e-4)


def _yaw_deg(pose: list[float]) -> float:
    return float(np.degrees(2 * np.arctan2(pose[6], pose[3])))


def test_pick_place_and_home_in_the_cell_put_the_box_where_asked(tmp_path: Path) -> None:
    """`control pick --place` then `control home` against `cell serve`, judged by its world.

    The 40x80x50 mm box picked at (0.40, 0.10) and put at (0.40, -0.05), its longer side at
    120 deg (the box turned 30 deg), ends within 5 mm and 3 deg of that in the world's
    physics, upright, the robot touching nothing on the way, and home is reached;
    OUT/scene.json has the box where it was put.
    """
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(_scene()))
    out, back = tmp_path / "pick", tmp_path / "home"
    with _cell({"objects": [BOX]}, tmp_path) as (endpoint, report):
        pick = run_control(
            "pick", "--driver", "sim", "--connect", endpoint, "--scene", str(scene),
            "--out", str(out), "--rerun", "off", "--place", "0.40,-0.05,120", timeout=300,
        )  # fmt: skip
        assert pick.returncode == 0, pick.stdout + pick.stderr
        home = run_control(
            "home", "--driver", "sim", "--connect", endpoint, "--scene",
            str(out / "scene.json"), "--out", str(back), timeout=120,
        )  # fmt: skip
        assert home.returncode == 0, home.stdout + home.stderr
    truth = json.loads(report.read_text())
    assert truth["collisions"]["steps"] == 0, truth["collisions"]
    now = truth["objects"]["target"]["now"]
    assert np.hypot(now[0] - 0.40, now[1] + 0.05) < 0.005, now
    assert abs(_yaw_deg(now) - 30.0) < 3.0, now
    assert abs(now[4]) < 0.01 and abs(now[5]) < 0.01, now  # upright: no tilt about x or y
    assert now[2] == pytest.approx(-0.12 + 0.025, abs=0.002)  # on the table top
    placed = json.loads((out / "pick.json").read_text())["place"]
    assert placed["status"] == "placed" and placed["at"] == [0.40, -0.05, pytest.approx(120.0)]
    written = json.loads((out / "scene.json").read_text())["objects"][0]
    assert written["position"][:2] == pytest.approx([0.40, -0.05])
    assert json.loads((back / "home.json").read_text())["status"] == "home"


@pytest.mark.parametrize(
    ("at", "names"),
    [("0.36,0.13", "obstacle_0"), ("0.64,0.30", "off the table")],
    ids=["on the cylinder", "off the table"],
)
def test_a_refused_place_moves_nothing_and_exits_2(tmp_path: Path, at: str, names: str) -> None:
    """`control pick --place` onto the example's cylinder, or off its table: refused, exit 2.

    The pick grasps; the place is refused before its first command: no step of it in the run.
    """
    out = tmp_path / "pick"
    proc = run_control(
        "pick", "--driver", "mock", "--policy", "oracle", "--rerun", "off", "--out", str(out),
        "--scene", str(Path(__file__).parents[1] / "twin/scenes/example.json"), "--place", at,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert names in proc.stderr.splitlines()[-1]
    result = json.loads((out / "pick.json").read_text())
    assert result["status"] == "grasped"
    assert result["place"]["status"] == "place-blocked"
    assert result["place"]["robot_seconds"] == 0.0
    phases = {row.split(",")[0] for row in (out / "ticks.csv").read_text().splitlines()[1:]}
    assert phases == {"approach", "servo", "descend", "close", "lift", "hold"}
    assert not (out / "scene.json").exists()


def test_fingers_stopping_far_from_the_twins_width_let_go_and_lift_nothing() -> None:
    """A 40x60x60 mm box at (0.30, -0.02) in the cell: the close squeezes it up and aside.

    The twin is the world's own box, yet the cell's fingers stop 15 mm narrower than its
    40 mm (they pinch it askew as it rises); the pick ends grasp-mismatch, opens the hand
    again and never lifts: the world's box stands back on the table, the fingers open.
    """
    from cell.driver import CellDriver
    from cell.world import WorldSpec
    from control.config import ServoConfig
    from control.pick import WIDTH_MISMATCH, _pad_gap, run_pick
    from control.policies import OraclePolicy
    from control.session import match_robot, prepare_session

    config = ServoConfig.for_policy("oracle")
    d = _scene()
    d["objects"][0].update(size=[0.04, 0.06, 0.06], position=[0.30, -0.02, -0.09])
    box = {**BOX, "size": [0.04, 0.06, 0.06], "position": [0.30, -0.02]}
    with CellDriver(WorldSpec.model_validate({"objects": [box]})) as arm:
        world = World(scene_from_dict(d))
        kin = match_robot(world, arm)
        q0, loop = prepare_session(world, kin, OraclePolicy, config, None)
        try:
            result = run_pick(world, kin, loop, q0, arm, config)
        finally:
            loop.close()
        arm.advance(0.5)
        gap = _pad_gap(arm)
        now = arm.cell.pose("target")
    assert result.status == "grasp-mismatch", result.reason
    stopped = float(result.reason.split("stopped at ")[1].split(" mm")[0])
    assert abs(stopped - 40.0) > WIDTH_MISMATCH * 1000
    phases = [name for name, _ in result.phases]
    assert "lift" not in phases and phases[-1] == "let go"
    assert now[2] == pytest.approx(-0.09, abs=0.002)  # back on the table, not lifted
    assert gap is not None and gap > 0.09  # the hand open again
