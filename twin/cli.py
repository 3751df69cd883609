"""The ``twin`` command line: build the virtualised scene and render its wrist views."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    help="The HIRO twin in MuJoCo: spawn a scene, solve the pre-grasp goal, render wrist views.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

EXAMPLE_SCENE = Path("fixtures/scenes/example/scene.json")


@app.callback()
def main() -> None:
    """The HIRO twin in MuJoCo: spawn a scene, solve the pre-grasp goal, render wrist views."""


def _size(preset: str, size: str | None) -> tuple[int, int]:
    from .camera import PRESETS

    if size is not None:
        try:
            w, h = (int(v) for v in size.lower().split("x"))
        except ValueError:
            raise typer.BadParameter(
                f"--size {size!r}: expected WIDTHxHEIGHT, e.g. 320x240"
            ) from None
        if not (0 < w <= 640 and 0 < h <= 480):
            raise typer.BadParameter(f"--size {size}: must lie within 1x1 .. 640x480")
        return w, h
    if preset not in PRESETS:
        raise typer.BadParameter(f"--preset {preset!r}: choose one of {', '.join(PRESETS)}")
    return PRESETS[preset]


@app.command()
def capture(
    scene: Annotated[Path, typer.Option(help="scene.json to virtualise")] = EXAMPLE_SCENE,
    out: Annotated[Path, typer.Option(help="output folder (created; files replaced)")] = Path(
        "runs/capture"
    ),
    preset: Annotated[
        str, typer.Option(help="image size preset: paper (640x480) or cpu")
    ] = "paper",
    size: Annotated[
        str | None, typer.Option(help="image size WIDTHxHEIGHT, overrides --preset")
    ] = None,
    joint_state: Annotated[
        Path | None, typer.Option(help="JSON of joint name -> angle [rad] for current.png")
    ] = None,
) -> None:
    """Write scene.json, twin.xml, goal.png, current.png and meta.json into OUT.

    Examples:
        twin capture --scene fixtures/scenes/example/scene.json --out runs/example
        twin capture --scene my_scene.json --out runs/mine --preset cpu
    """
    width, height = _size(preset, size)
    from perception import PerceptionError, load_scene

    from .capture import capture as run_capture
    from .capture import load_joint_state
    from .errors import TwinError

    try:
        state = load_joint_state(joint_state) if joint_state else None
        result = run_capture(load_scene(scene), out, width, height, state)
    except (PerceptionError, TwinError) as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(2) from None
    print(f"goal image: {result.out_dir / 'goal.png'}")
    print(f"current image: {result.out_dir / 'current.png'}")
    print(f"twin, scene and meta: {result.out_dir}/{{twin.xml,scene.json,meta.json}}")


if __name__ == "__main__":
    app()
