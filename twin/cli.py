"""The ``twin`` command line: build the virtualised scene and render its wrist views."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated, NoReturn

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
    scene: Annotated[Path | None, typer.Option(help="scene.json to virtualise")] = None,
    rgbd: Annotated[
        Path | None,
        typer.Option(help="an RGBD scene folder, or a folder of them (searched recursively)"),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="output folder (created; files replaced)")
    ] = None,
    preset: Annotated[
        str, typer.Option(help="image size preset: paper (640x480) or cpu")
    ] = "paper",
    size: Annotated[
        str | None, typer.Option(help="image size WIDTHxHEIGHT, overrides --preset")
    ] = None,
    joint_state: Annotated[
        Path | None, typer.Option(help="JSON of joint name -> angle [rad] for current.png")
    ] = None,
    target: Annotated[
        str,
        typer.Option(help="--rgbd: how to pick the target: colour, largest, index:N, pixel:U,V"),
    ] = "colour",
    rerun: Annotated[
        str, typer.Option(help="telemetry: save (OUT/capture.rrd), FILE.rrd, serve, spawn or off")
    ] = "save",
) -> None:
    """Virtualise a scene: write scene.json, twin.xml, goal.png, current.png and meta.json.

    With --rgbd, perception runs first and each scene folder also gets overlay.png (the fitted
    primitives over the colour image) and perception.json (notes, camera motion, timings).

    Examples:
        twin capture --scene fixtures/scenes/example/scene.json --out runs/example
        twin capture --rgbd fixtures/
        twin capture --rgbd fixtures/rgbd/single_box --out runs/box --target largest
    """
    width, height = _size(preset, size)
    if (scene is None) == (rgbd is None):
        scene = EXAMPLE_SCENE if rgbd is None else scene
    if scene is not None and rgbd is not None:
        _fail("give either --scene or --rgbd, not both")
    from perception import PerceptionError, load_scene

    from .capture import capture as run_capture
    from .capture import load_joint_state
    from .errors import TwinError
    from .telemetry import TelemetryError, telemetry_session

    try:
        state = load_joint_state(joint_state) if joint_state else None
        if scene is not None:
            dest = out or Path("runs/capture")
            with telemetry_session(rerun, dest, "capture") as tel:
                result = run_capture(load_scene(scene), dest, width, height, state, tel)
            print(f"goal image: {result.out_dir / 'goal.png'}")
            print(f"current image: {result.out_dir / 'current.png'}")
            print(f"twin, scene and meta: {result.out_dir}/{{twin.xml,scene.json,meta.json}}")
            return
        from .capture_rgbd import capture_rgbd, parse_target, scene_folders

        assert rgbd is not None
        folders = scene_folders(rgbd)
        choice = parse_target(target)
    except (PerceptionError, TwinError, TelemetryError, ValueError) as err:
        _fail(str(err))
    failed = 0
    for folder in folders:  # one bad folder does not stop the others
        dest = (
            out
            if out is not None and len(folders) == 1
            else ((out or Path("runs/capture")) / folder.name)
        )
        try:
            with telemetry_session(rerun, dest, "capture") as tel:
                res = capture_rgbd(folder, dest, width, height, state, choice, tel)
        except (PerceptionError, TwinError, TelemetryError, ValueError) as err:
            print(f"error: {folder}: {err}", file=sys.stderr)
            failed += 1
            continue
        kinds = ", ".join(f"{o.id}={o.kind}" for o in res.scene.objects)
        print(f"{folder}: {kinds} -> {dest}/goal.png, {dest}/overlay.png")
        for note in res.notes:
            print(f"  note: {note}")
    if failed:
        raise typer.Exit(2)


@app.command()
def fixtures(
    out: Annotated[Path, typer.Option(help="folder to (re)write")] = Path("fixtures/rgbd"),
) -> None:
    """Render the RGBD fixtures: the twin seen by a virtual tabletop RGBD camera, with truth.

    Examples:
        twin fixtures --out fixtures/rgbd
    """
    from .rgbd_fixtures import make_fixtures

    for path in make_fixtures(out):
        print(f"wrote {path}")


@app.command()
def dataset(
    network: Annotated[str, typer.Argument(help="approach (image pairs) or avoid (safety maps)")],
    out: Annotated[Path, typer.Option(help="data set folder (created; a rerun resumes it)")],
    set_name: Annotated[
        str | None,
        typer.Option("--set", help="approach: A, B, C, heldout (paper §6.2) or fine; avoid: avoid"),
    ] = None,
    size: Annotated[
        int | None,
        typer.Option(help="samples; default A, B, avoid, fine 20,000, C 12,000 (paper's)"),
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of every shard's generator")] = 0,
    workers: Annotated[int, typer.Option(help="worker processes (one EGL context each)")] = 0,
    preset: Annotated[str, typer.Option(help="image size preset: cpu (128x96) or paper")] = "cpu",
    shard_size: Annotated[int, typer.Option(help="samples per shard")] = 500,
) -> None:
    """Generate training data in the twin into resumable NumPy shards (see twin/dataset.py).

    Interrupt at any time: rerunning the same command generates only the missing shards.

    Examples:
        twin dataset approach --set A --out data/A
        twin dataset approach --set B --size 10000 --out data/B --workers 2
        twin dataset approach --set heldout --size 1500 --seed 1 --out data/heldout
        twin dataset approach --set fine --size 20000 --out data/fine
        twin dataset avoid --size 10000 --out data/avoid
    """
    import os

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from .dataset import DEFAULT_SIZES, generate, plan
    from .errors import TwinError

    if network not in ("approach", "avoid"):
        _fail(f"network {network!r}: choose approach or avoid")
    chosen = set_name or ("avoid" if network == "avoid" else "A")
    if (network == "avoid") != (chosen == "avoid"):
        _fail(
            f"--set {chosen}: {network} data has sets "
            + ("avoid" if network == "avoid" else "A, B, C, heldout, fine")
        )
    if size is not None and size <= 0:
        _fail(f"--size {size}: must be positive")
    if shard_size <= 0:
        _fail(f"--shard-size {shard_size}: must be positive")
    width, height = _size(preset, None)
    total = size or DEFAULT_SIZES.get(chosen, 0)
    try:
        tasks = plan(out, chosen, total, seed, width, height, shard_size)
    except TwinError as err:
        _fail(str(err))
    done = total - sum(t.count for t in tasks)
    n_workers = workers or os.cpu_count() or 1
    columns = (
        *Progress.get_default_columns()[:1],
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns) as bar:
        job = bar.add_task(f"set {chosen} ({width}x{height})", total=total, completed=done)
        generate(tasks, n_workers, lambda n: bar.advance(job, n))
    kept = math.ceil(total / shard_size) - len(tasks)
    print(f"{out}: {total} samples of set {chosen}; {len(tasks)} shards new, {kept} kept")


def _fail(message: str) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
