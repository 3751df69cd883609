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


@app.command()
def serve(
    world: Annotated[Path, typer.Option(help="world file (JSON): the table and its objects")],
    endpoint: Annotated[str, typer.Option(help="zenoh endpoint to listen on")] = (
        "tcp/127.0.0.1:7447"
    ),
    namespace: Annotated[str, typer.Option(help="ROS namespace of the keys")] = "hiro",
    rate: Annotated[float, typer.Option(help="state rate [Hz]")] = 100.0,
    report: Annotated[
        Path | None, typer.Option(help="write the world's truth here when stopped (JSON)")
    ] = None,
) -> None:
    """Serve the simulated cell until Ctrl-C or SIGTERM; physics at 1 kHz.

    Examples:
        cell serve --world world.json --endpoint tcp/127.0.0.1:7460 --report truth.json
        control pick --driver sim --connect tcp/127.0.0.1:7460 --scene runs/cap/scene.json
    """
    import signal
    import threading

    from drivers.bus import bus_config
    from drivers.server import DriverServer
    from perception.files import write_json

    from .driver import CellDriver
    from .world import WorldError, load_world

    try:
        arm = CellDriver(load_world(world))
    except WorldError as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(2) from None
    cfg = bus_config(endpoint=endpoint, namespace=namespace)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with arm:
        server = DriverServer(arm, cfg, rate_hz=rate)
        ready = threading.Event()

        def announce() -> None:
            if ready.wait(30):
                print(f"cell {world} listening on {endpoint}", flush=True)

        threading.Thread(target=announce, daemon=True).start()
        server.serve(stop, ready)
    if report is not None:
        write_json(report, arm.truth())
    print(f"stopped: {dict(server.stats)}", flush=True)


@app.command()
def snapshot(
    world: Annotated[Path, typer.Option(help="world file (JSON): the table and its objects")],
    out: Annotated[Path, typer.Option(help="scene folder to write (replaced)")],
    width: Annotated[int, typer.Option(help="image width [px]: 640 or 1280")] = 640,
    height: Annotated[int, typer.Option(help="image height [px]: 480 or 720")] = 480,
    seed: Annotated[int, typer.Option(help="seed of the sensor's noise")] = 0,
    tell_pose: Annotated[
        bool, typer.Option(help="write the camera's true pose into camera.json")
    ] = False,
) -> None:
    """One frame of the cell's RGB-D camera, the world at rest, as a scene folder.

    The camera stands across the table looking back at HIRO; its pose is in camera.json only
    with --tell-pose (a rehearsal without calibration).

    Examples:
        cell snapshot --world world.json --out runs/cellframe --tell-pose
        twin capture --rgbd runs/cellframe --out runs/cellcap
    """
    from .camera import snapshot as take
    from .world import Cell, WorldError, load_world

    try:
        cell = Cell(load_world(world))
    except WorldError as err:
        print(f"error: {err}", file=sys.stderr)
        raise typer.Exit(2) from None
    for _ in range(300):  # let the objects come to rest
        cell.step(cell.arm_q)
    take(cell, out, width, height, seed=seed, tell_pose=tell_pose)
    print(f"{world}: {width}x{height} frame -> {out}")


if __name__ == "__main__":
    app()
