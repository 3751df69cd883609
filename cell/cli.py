"""The ``cell`` command line: a simulated cell served as a robot on the bus.

``cell serve`` runs the world of :mod:`cell.world` behind the same bus keys and messages as
``drivers serve`` (joint states, commands, the hand), its driver kind ``sim``: every
``--connect`` command of the stack drives it with ``--driver sim``. The world's truth (where
each object is) is written only to ``--report`` when it stops.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    help="The simulated cell: a world apart from the twin, served as HIRO on the bus.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


@app.callback()
def main() -> None:
    """The simulated cell: a world apart from the twin, served as HIRO on the bus."""


def _world(world: Path | None, seed: int | None):
    """The world of a file, or the random one of a seed; bad input is one line and exit 2."""
    from .random_world import random_world
    from .world import WorldError, load_world

    if (world is None) == (seed is None):
        print("error: give --world FILE or --seed N", file=sys.stderr)
        raise typer.Exit(2)
    try:
        return load_world(world) if world is not None else random_world(seed)
    except WorldError as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(2) from None


WorldOpt = Annotated[Path | None, typer.Option(help="world file (JSON): the table and its objects")]
SeedOpt = Annotated[int | None, typer.Option(help="instead of --world: the random world of seed N")]


@app.command()
def world(
    seed: Annotated[int, typer.Option(help="seed of the random world")],
    out: Annotated[Path, typer.Option(help="world file to write (JSON)")],
) -> None:
    """Write the random world of a seed (what `cell serve --seed` serves) as a world file.

    Examples:
        cell world --seed 7 --out world.json
    """
    from perception.files import write_json

    from .random_world import random_world

    write_json(out, random_world(seed).model_dump(mode="json"))
    print(f"seed {seed} -> {out}")


@app.command()
def serve(
    world: WorldOpt = None,
    seed: SeedOpt = None,
    endpoint: Annotated[str, typer.Option(help="zenoh endpoint to listen on")] = (
        "tcp/127.0.0.1:7447"
    ),
    namespace: Annotated[str, typer.Option(help="ROS namespace of the keys")] = "hiro",
    rate: Annotated[float, typer.Option(help="state rate [Hz]")] = 100.0,
    camera: Annotated[
        bool, typer.Option(help="publish the cell's RGB-D camera as realsense-ros does")
    ] = False,
    camera_namespace: Annotated[str, typer.Option(help="the camera's ROS namespace")] = "camera",
    camera_rate: Annotated[float, typer.Option(help="the camera's frame rate [Hz]")] = 15.0,
    camera_size: Annotated[str, typer.Option(help="its images: 1280x720 or 640x480")] = (
        "1280x720"
    ),
    report: Annotated[
        Path | None,
        typer.Option(help="write the world's truth here when stopped, and on SIGUSR1 (JSON)"),
    ] = None,
) -> None:
    """Serve the simulated cell until Ctrl-C or SIGTERM; physics at 1 kHz.

    SIGUSR1 writes the --report of the world as it is now, for a judge between tasks (the
    stack never reads it).

    With --camera its RGB-D camera publishes /camera/color/image_raw,
    /camera/aligned_depth_to_color/image_raw and /camera/color/camera_info on the same
    router, in a process of its own.

    Examples:
        cell serve --world world.json --endpoint tcp/127.0.0.1:7460 --report truth.json
        control pick --driver sim --connect tcp/127.0.0.1:7460 --scene runs/cap/scene.json
        cell serve --seed 7 --camera --camera-rate 5
        twin capture --ros-camera /camera --ros-endpoint tcp/127.0.0.1:7447
    """
    import signal
    import threading
    from contextlib import nullcontext

    from drivers.bus import bus_config
    from drivers.server import DriverServer
    from perception.files import write_json

    from .driver import CellDriver
    from .ros_camera import CameraProcess

    sizes = {"1280x720": (1280, 720), "640x480": (640, 480)}
    if camera_size not in sizes:
        print(f"error: --camera-size {camera_size}: give 1280x720 or 640x480", file=sys.stderr)
        raise typer.Exit(2)
    if camera_rate <= 0:
        print(f"error: --camera-rate {camera_rate}: must be positive", file=sys.stderr)
        raise typer.Exit(2)
    spec = _world(world, seed)
    arm = CellDriver(spec)

    def write_report() -> None:
        write_json(report, arm.truth() | {"camera": {"T_world_camera": _camera_pose(spec)}})

    cfg = bus_config(endpoint=endpoint, namespace=namespace)
    stop, ask = threading.Event(), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: ask.set())
    with arm:
        server = DriverServer(arm, cfg, rate_hz=rate)
        ready = threading.Event()
        serving = threading.Thread(target=server.serve, args=(stop, ready), name="server")
        serving.start()
        if not ready.wait(30):
            stop.set()
        lens = (
            CameraProcess(
                spec, cfg.model_copy(update={"namespace": camera_namespace}),
                lambda: arm.cell.data.qpos.copy(), camera_rate, *sizes[camera_size],
            )
            if camera and ready.is_set()
            else nullcontext()
        )  # fmt: skip
        with lens:
            if ready.is_set():
                seen = f", camera on /{camera_namespace.strip('/')}" if camera else ""
                print(f"cell {world or f'seed {seed}'} listening on {endpoint}{seen}", flush=True)
            while serving.is_alive() and not stop.wait(0.05):
                if ask.is_set() and report is not None:  # a judge's look at the world now
                    ask.clear()
                    write_report()
        stop.set()
        serving.join()
    if report is not None:
        write_report()
    print(f"stopped: {dict(server.stats)}", flush=True)


def _camera_pose(spec) -> list[list[float]]:
    """The world's camera pose in WAIST, OpenCV axes (as camera.json and calibration hold it)."""
    from .camera import opencv, placed

    return opencv(placed(spec)).tolist()


@app.command()
def snapshot(
    out: Annotated[Path, typer.Option(help="scene folder to write (replaced)")],
    world: WorldOpt = None,
    seed: SeedOpt = None,
    width: Annotated[int, typer.Option(help="image width [px]: 1280 or 640")] = 1280,
    height: Annotated[int, typer.Option(help="image height [px]: 720 or 480")] = 720,
    noise_seed: Annotated[int, typer.Option(help="seed of the sensor's noise")] = 0,
    tell_pose: Annotated[
        bool, typer.Option(help="write the camera's true pose into camera.json")
    ] = False,
    report: Annotated[
        Path | None, typer.Option(help="write the camera's true pose here (JSON, OpenCV axes)")
    ] = None,
) -> None:
    """One frame of the cell's RGB-D camera, the world at rest, as a scene folder.

    The camera stands where the world places it, across the table looking back at HIRO; at
    1280x720 it sees the whole table, at 640x480 (the same vertical field, cropped to 4:3)
    only its middle. Its pose is in camera.json only with --tell-pose (a rehearsal without
    calibration).

    Examples:
        cell snapshot --world world.json --out runs/cellframe --tell-pose
        cell snapshot --seed 7 --out runs/cellframe --report runs/camera_truth.json
        twin capture --rgbd runs/cellframe --out runs/cellcap
    """
    from perception.files import write_json

    from .camera import snapshot as take
    from .world import Cell

    cell = Cell(_world(world, seed))
    for _ in range(300):  # let the objects come to rest
        cell.step(cell.arm_q)
    pose = take(cell, out, width, height, seed=noise_seed, tell_pose=tell_pose)
    if report is not None:
        write_json(report, {"T_world_camera": pose.tolist()})
    print(f"{world or f'seed {seed}'}: {width}x{height} frame -> {out}")


if __name__ == "__main__":
    app()
