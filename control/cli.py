"""The ``control`` command line: the servo loop and its evaluation."""

from __future__ import annotations

import typer

app = typer.Typer(
    help="Visual servoing in the twin: goal pose, kinematics and (later) the servo loop.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def main() -> None:
    """Visual servoing in the twin."""


@app.command()
def goal(
    scene: str = "fixtures/scenes/example/scene.json",
) -> None:
    """Print the pre-grasp goal of a scene: camera pose and left-arm joint angles.

    Examples:
        control goal --scene fixtures/scenes/example/scene.json
    """
    import sys
    from pathlib import Path

    import numpy as np

    from perception import PerceptionError, load_scene
    from twin.errors import TwinError
    from twin.goal import goal_pose
    from twin.kinematics import ArmKinematics
    from twin.robot import ARM_JOINTS
    from twin.world import World

    try:
        world = World(load_scene(Path(scene)))
        result = goal_pose(world, ArmKinematics())
    except (PerceptionError, TwinError) as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(2) from None
    np.set_printoptions(precision=4, suppress=True)
    print("camera pose (WAIST frame, MuJoCo camera axes):")
    print(result.camera_pose)
    for name, q in zip(ARM_JOINTS, result.q, strict=True):
        print(f"{name}: {q:+.5f} rad ({np.degrees(q):+.2f} deg)")


if __name__ == "__main__":
    app()
