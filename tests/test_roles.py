"""The target is one the hand can take: a fitted primitive no wider than the open fingers allow."""

from __future__ import annotations

import json

import numpy as np
import pytest

from perception import scene_from_dict
from perception.overlay import dashes
from perception.primitives import Fit
from perception.roles import GRASP_WIDTH, TargetChoice, choose_target
from twin.errors import UnreachableError
from twin.examples import EXAMPLE_SCENE
from twin.goal import goal_pose
from twin.kinematics import ArmKinematics
from twin.world import World

from .conftest import run_control

WHITE = np.array([240.0, 240.0, 240.0])
GREY = np.array([120.0, 120.0, 120.0])


def _fit(kind: str, across: float, made: str = "primitive", x: float = 0.4) -> Fit:
    size = (across, across, 0.05) if kind == "cylinder" else (across, 0.12, 0.05)
    return Fit(kind, np.array([x, 0.0, -0.095]), 0.0, size, 0.001, 0.9, 500, made)


def _choose(fits: list[Fit], colours: list[np.ndarray], **rule) -> int:
    pixels = [np.array([100.0 * i, 0.0]) for i in range(len(fits))]
    return choose_target(fits, TargetChoice(**rule), pixels, colours)


@pytest.mark.parametrize("kind", ["box", "cylinder"])
def test_the_widest_target_is_what_the_twins_fingers_pass_down(kind: str) -> None:
    """GRASP_WIDTH against the twin's hand, on a 120 mm tall box or can.

    That wide, the grasp is planned; 1 mm wider, the fingers touch it on their way down
    (MuJoCo's contacts).
    """
    from control.grasp import GraspError, plan_grasp

    kin, goal = ArmKinematics(), None
    for width, ok in ((GRASP_WIDTH, True), (GRASP_WIDTH + 0.001, False)):
        d = json.loads(EXAMPLE_SCENE.read_text())
        d["objects"] = [d["objects"][0]]
        t = d["objects"][0]
        t.pop("size")
        if kind == "box":
            t["size"] = [width, 0.12, 0.12]
        else:
            t.update(kind="cylinder", radius=width / 2, height=0.12)
        t["position"] = [0.40, 0.05, d["table"]["height"] + 0.06]
        world = World(scene_from_dict(d))
        goal = goal or goal_pose(world, kin)  # the wider one's goal refuses it: the same pose
        if ok:
            assert plan_grasp(world, kin, goal.q).depth > 0.03
        else:
            with pytest.raises(GraspError, match="touches target"):
                plan_grasp(world, kin, goal.q)


@pytest.mark.parametrize(("across", "chosen"), [(0.0675, 0), (0.0685, 1)], ids=["fits", "too wide"])
def test_a_white_target_wider_than_the_hand_takes_is_passed_over(
    across: float, chosen: int
) -> None:
    """The white 67.5 mm can is taken, a 68.5 mm one passed over for the grey box."""
    fits = [_fit("cylinder", across), _fit("box", 0.05, x=0.5)]
    assert _choose(fits, [WHITE, GREY]) == chosen


def test_an_envelope_is_never_the_target_while_a_primitive_is_there() -> None:
    """By colour, largest or pixel: the white envelope loses to the grey fitted box."""
    fits = [_fit("box", 0.05, "envelope"), _fit("box", 0.05, x=0.5)]
    assert _choose(fits, [WHITE, GREY]) == 1
    assert _choose(fits, [WHITE, GREY], by="largest") == 1
    assert _choose(fits, [WHITE, GREY], by="pixel", pixel=(0.0, 0.0)) == 1
    assert _choose(fits, [WHITE, GREY], by="index", index=0) == 0  # named: taken as named


def test_with_nothing_the_hand_can_take_the_rule_still_names_one() -> None:
    """The scene is still made (the goal says why it cannot be grasped)."""
    fits = [_fit("box", 0.10), _fit("box", 0.12, x=0.5)]
    assert _choose(fits, [GREY, WHITE]) == 1


def _scene_with_target(**target) -> World:
    d = json.loads(EXAMPLE_SCENE.read_text())
    t = d["objects"][0]
    t.pop("size", None)
    t.update(target)
    return World(scene_from_dict(d))


@pytest.mark.parametrize(
    ("target", "why"),
    [
        ({"kind": "box", "size": [0.1, 0.12, 0.04]}, "box 100.0 mm across, wider than the 68.0 mm"),
        ({"kind": "cylinder", "radius": 0.035, "height": 0.04}, "cylinder 70.0 mm across"),
        ({"kind": "box", "size": [0.05, 0.1, 0.04], "fit": "envelope"}, "an envelope"),
    ],
    ids=["wide box", "wide can", "envelope"],
)
def test_the_goal_says_why_the_hand_cannot_take_the_target(target: dict, why: str) -> None:
    world = _scene_with_target(**target)
    with pytest.raises(UnreachableError, match="hand cannot take it") as err:
        goal_pose(world, ArmKinematics())
    assert why in str(err.value) and "objects[0] (target)" in str(err.value)


def test_the_same_box_fitted_as_a_primitive_has_a_goal() -> None:
    """The envelope case above differs only in how it was made."""
    world = _scene_with_target(kind="box", size=[0.05, 0.1, 0.04], fit="primitive")
    assert goal_pose(world, ArmKinematics()).q.shape == (6,)


def test_an_envelope_is_drawn_in_dashes_half_on_half_off() -> None:
    """A 60 px edge: 5 dashes of 6 px, 6 px apart, the first from its start."""
    line = np.array([[10.0, 20.0], [70.0, 20.0]])
    pieces = dashes(line)
    assert len(pieces) == 5
    starts = [p[0, 0] for p in pieces]
    assert starts == pytest.approx([10, 22, 34, 46, 58])
    assert sum(np.linalg.norm(p[1] - p[0]) for p in pieces) == pytest.approx(30.0)


def test_control_goal_on_a_too_wide_target_exits_2_saying_why(tmp_path) -> None:
    """What a user runs on a scene whose only graspable-looking object is a 100 mm box."""
    d = json.loads(EXAMPLE_SCENE.read_text())
    d["objects"] = [d["objects"][0]]
    d["objects"][0]["size"] = [0.1, 0.14, 0.04]
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(d))
    proc = run_control("goal", "--scene", str(path), timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "box 100.0 mm across, wider than the 68.0 mm the open hand takes" in line
