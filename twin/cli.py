"""The ``twin`` command line: build the virtualised scene and render its wrist views."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from perception.scene import NOMINAL_TABLE

from .choices import Network, Preset
from .examples import EXAMPLE_SCENE
from .sources import ROUTER

app = typer.Typer(
    help="The HIRO twin in MuJoCo: spawn a scene, solve the pre-grasp goal, render wrist views.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click errors: one "Error: ..." line naming the option
)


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
    return PRESETS[preset]


RgbdOpt = Annotated[
    Path | None,
    typer.Option(help="an RGBD scene folder, or a folder of them (searched recursively)"),
]
RealsenseOpt = Annotated[bool, typer.Option("--realsense", help="a live RealSense camera")]
SerialOpt = Annotated[str | None, typer.Option(help="--realsense: the camera's serial number")]
RecordingOpt = Annotated[
    Path | None, typer.Option(help="a RealSense recording (.db3, or .bag from older SDKs)")
]
RosCameraOpt = Annotated[
    str | None,
    typer.Option(
        help="a camera's ROS 2 namespace (realsense-ros's topics, e.g. /camera, or "
        "/camera/camera for realsense-ros 4.x) over rmw_zenoh"
    ),
]
RosEndpointOpt = Annotated[
    str, typer.Option(help="--ros-camera: the zenoh router (rmw_zenohd, cell serve)")
]
CalibrationOpt = Annotated[
    Path | None,
    typer.Option(
        help="calibration.json from `twin calibrate` (a live camera reads the default one: "
        "$TWINSERVO_CALIBRATION or ~/.config/twinservo/calibration.json)"
    ),
]
JointStateOpt = Annotated[
    Path | None,
    typer.Option(help="JSON of joint name -> angle [rad]: the robot now (default: home)"),
]
TargetOpt = Annotated[
    str, typer.Option(help="how to pick the target: colour, largest, index:N, pixel:U,V")
]
WorkspaceOpt = Annotated[
    str | None,
    typer.Option(help="x0,y0,z0,x1,y1,z1 in WAIST [m]: points outside are dropped"),
]


def _floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(f"{flag} {text!r}: expected {n} comma-separated numbers")
    return values


def _sources(
    rgbd: Path | None,
    realsense: bool,
    serial: str | None,
    recording: Path | None,
    ros_camera: str | None = None,
    ros_endpoint: str = ROUTER,
):
    """(choice, folders): the folders to read one by one for --rgbd, else [None]."""
    from .sources import SourceChoice, scene_folders

    choice = SourceChoice(rgbd, realsense, serial, recording, ros_camera, ros_endpoint)
    choice.check()
    return choice, (scene_folders(rgbd) if rgbd is not None else [None])


def _each_source(choice, folders: list, out_of, run, errors: tuple) -> None:
    """Run ``run(source, dest)`` for every source; one bad source does not stop the others.

    ``out_of(source, several)`` names the output folder; ``run`` returns (summary, notes).
    Each failure is one line on stderr, and any makes the command exit 2.
    """
    from .sources import read

    failed = 0
    for folder in folders:
        try:
            source = read(choice, folder)
            summary, notes = run(source, out_of(source, len(folders) > 1))
        except errors as err:
            print(f"error: {err}", file=sys.stderr)
            failed += 1
            continue
        print(f"{source.origin}: {summary}")
        for note in notes:
            if note.startswith("warning: "):
                print(note, file=sys.stderr)
            else:
                print(f"  note: {note}")
    if failed:
        raise typer.Exit(2)


def _calibration(path: Path | None, live: bool):
    """The calibration to use and its file: the one given, or a live camera's default one."""
    from perception.calibration import camera_bumps, default_path, load_calibration

    if path is None and live and default_path().is_file():
        path = default_path()
    if path is None:
        return None, None
    cal = load_calibration(path)
    for warning in cal.warnings(camera_bumps(path)):
        print(f"warning: {path}: {warning}", file=sys.stderr)
    return cal, path


def _report_bumps(notes: list[str], calibration: Path | None) -> None:
    """A capture that saw the camera bumped records it beside the calibration and says so."""
    import datetime as dt

    from perception.calibration import BUMPS_FILE, report_bump

    from .capture_rgbd import BUMP

    if calibration is not None and any(n.startswith(BUMP) for n in notes):
        report_bump(calibration, dt.datetime.now(dt.UTC))
        print(
            f"warning: {calibration}: the camera was bumped (recorded in {BUMPS_FILE}); "
            "recalibrate before the next pick",
            file=sys.stderr,
        )


def _perception_config(target: str, workspace: str | None):
    from perception.pipeline import PerceptionConfig

    from .capture_rgbd import parse_target

    box = None if workspace is None else _floats(workspace, 6, "--workspace")
    return PerceptionConfig(target=parse_target(target), workspace=box)


@app.command()
def perceive(
    out: Annotated[Path, typer.Option(help="output folder (created; files replaced)")],
    rgbd: RgbdOpt = None,
    realsense: RealsenseOpt = False,
    serial: SerialOpt = None,
    recording: RecordingOpt = None,
    ros_camera: RosCameraOpt = None,
    ros_endpoint: RosEndpointOpt = ROUTER,
    calibration: CalibrationOpt = None,
    joint_state: JointStateOpt = None,
    target: TargetOpt = "colour",
    workspace: WorkspaceOpt = None,
) -> None:
    """Perception alone: scene.json, overlay.png and perception.json, no twin.

    For a scene the twin refuses, or a cell other than HIRO's.

    Examples:
        twin perceive --rgbd fixtures/rgbd/target_obstacles --out runs/perceive
        twin perceive --recording table.db3 --calibration calibration.json --out runs/p
    """
    from perception import PerceptionError

    from .capture import load_joint_state
    from .capture_rgbd import perceive_source, scene_summary
    from .errors import TwinError

    try:
        choice, folders = _sources(rgbd, realsense, serial, recording, ros_camera, ros_endpoint)
        cal, cal_path = _calibration(calibration, realsense)
        state = load_joint_state(joint_state) if joint_state else None
        cfg = _perception_config(target, workspace)
    except (PerceptionError, TwinError) as err:
        _fail(str(err))

    def run(source, dest):
        p = perceive_source(source, dest, cfg, cal, state)
        _report_bumps(p.notes, cal_path)
        return f"{scene_summary(p.scene)} -> {dest}/scene.json, overlay.png", p.notes

    _each_source(
        choice,
        folders,
        lambda source, several: out / source.name if several else out,
        run,
        (PerceptionError, TwinError),
    )


@app.command()
def capture(
    scene: Annotated[Path | None, typer.Option(help="scene.json to virtualise")] = None,
    rgbd: RgbdOpt = None,
    realsense: RealsenseOpt = False,
    serial: SerialOpt = None,
    recording: RecordingOpt = None,
    ros_camera: RosCameraOpt = None,
    ros_endpoint: RosEndpointOpt = ROUTER,
    out: Annotated[
        Path | None, typer.Option(help="output folder (created; files replaced)")
    ] = None,
    calibration: CalibrationOpt = None,
    preset: Annotated[
        Preset, typer.Option(help="image size preset: paper (640x480) or cpu (128x96)")
    ] = Preset.paper,
    size: Annotated[
        str | None, typer.Option(help="image size WIDTHxHEIGHT, overrides --preset")
    ] = None,
    joint_state: JointStateOpt = None,
    target: TargetOpt = "colour",
    workspace: WorkspaceOpt = None,
    rerun: Annotated[
        str, typer.Option(help="telemetry: save (OUT/capture.rrd), FILE.rrd, serve, spawn or off")
    ] = "save",
) -> None:
    """Virtualise a scene: write scene.json, twin.xml, goal.png, current.png and meta.json.

    From frames (--rgbd, --realsense, --recording, --ros-camera), perception runs first and
    each scene also gets overlay.png (the fitted primitives over the colour image) and
    perception.json. When the twin refuses a perceived scene, those two stay so the overlay
    shows why.

    Examples:
        twin capture --scene runs/cap/scene.json --out runs/example
        twin capture --rgbd fixtures/
        twin capture --recording table.db3 --calibration calibration.json --out runs/cell
        twin capture --realsense --out runs/live
        twin capture --ros-camera /camera --ros-endpoint tcp/127.0.0.1:7447 --out runs/ros
    """
    width, height = _size(preset, size)
    framed = rgbd is not None or realsense or recording is not None or ros_camera is not None
    if scene is not None and framed:
        _fail(
            "give either --scene or a source of frames (--rgbd, --realsense, --recording, "
            "--ros-camera)"
        )
    from perception import PerceptionError, load_scene

    from .capture import capture as run_capture
    from .capture import load_joint_state
    from .capture_rgbd import capture_source, clear_perception_outputs, scene_summary
    from .errors import TwinError
    from .telemetry import TelemetryError, telemetry_session

    try:
        state = load_joint_state(joint_state) if joint_state else None
        if not framed:
            path = scene or EXAMPLE_SCENE
            dest = out or Path("runs/capture")
            with telemetry_session(rerun, dest, "capture") as tel:
                result = run_capture(load_scene(path), dest, width, height, state, tel, str(path))
            clear_perception_outputs(dest)
            print(f"goal image: {result.out_dir / 'goal.png'}")
            print(f"current image: {result.out_dir / 'current.png'}")
            print(f"twin, scene and meta: {result.out_dir}/{{twin.xml,scene.json,meta.json}}")
            return
        choice, folders = _sources(rgbd, realsense, serial, recording, ros_camera, ros_endpoint)
        cal, cal_path = _calibration(calibration, realsense)
        cfg = _perception_config(target, workspace)
    except (PerceptionError, TwinError, TelemetryError) as err:
        _fail(str(err))

    def run(source, dest):
        with telemetry_session(rerun, dest, "capture") as tel:
            res = capture_source(source, dest, width, height, state, cfg, cal, tel)
        _report_bumps(res.notes, cal_path)
        return f"{scene_summary(res.scene)} -> {dest}/goal.png, {dest}/overlay.png", res.notes

    _each_source(
        choice,
        folders,
        lambda source, several: (
            out if out is not None and not several else (out or Path("runs/capture")) / source.name
        ),
        run,
        (PerceptionError, TwinError, TelemetryError),
    )


@app.command()
def record(
    out: Annotated[Path, typer.Option(help="the recording to write (.db3)")],
    seconds: Annotated[float, typer.Option(help="how long to record a live camera [s]")] = 3.0,
    serial: SerialOpt = None,
    rgbd: Annotated[
        Path | None,
        typer.Option(help="write this RGBD folder's frames instead (the SDK's software device)"),
    ] = None,
    ros_camera: RosCameraOpt = None,
    ros_endpoint: RosEndpointOpt = ROUTER,
    frames: Annotated[int, typer.Option(help="--ros-camera: how many frames to record")] = 10,
) -> None:
    """Save a RealSense recording: from a live camera, an RGBD folder's frames, or ROS topics.

    Examples:
        twin record --out runs/table.db3 --seconds 3
        twin record --rgbd fixtures/rgbd/single_box --out runs/single_box.db3
        twin record --ros-camera /camera --frames 10 --out runs/cell.db3
    """
    from perception import PerceptionError, realsense
    from perception.rgbd import load_folder

    if seconds <= 0:
        _fail(f"--seconds {seconds}: must be positive")
    if frames <= 0:
        _fail(f"--frames {frames}: must be positive")
    if rgbd is not None and ros_camera is not None:
        _fail("give at most one of --rgbd, --ros-camera")
    try:
        if rgbd is not None:
            path = realsense.record_frames(load_folder(rgbd), out)
        elif ros_camera is not None:
            from perception.ros_camera import read_frames

            path = realsense.record_frames(read_frames(ros_camera, ros_endpoint, frames), out)
        else:
            path = realsense.record_live(out, seconds, serial)
    except PerceptionError as err:
        _fail(str(err))
    print(f"recording: {path}")


@app.command()
def calibrate(
    out: Annotated[Path, typer.Option(help="calibration.json to write")],
    board_origin: Annotated[
        str,
        typer.Option(
            help="x,y,yaw of the board's origin corner in WAIST [m, m, deg] (board face up, "
            "its x axis along yaw)"
        ),
    ],
    table_height: Annotated[
        float, typer.Option(help="z of the table top in WAIST [m] (the board lies on it)")
    ] = NOMINAL_TABLE.height,
    board_thickness: Annotated[float, typer.Option(help="[m]")] = 0.002,
    squares: Annotated[str, typer.Option(help="board squares along x,y")] = "7,5",
    square: Annotated[float, typer.Option(help="square side [m]")] = 0.04,
    marker: Annotated[float, typer.Option(help="marker side [m]")] = 0.03,
    rgbd: RgbdOpt = None,
    realsense: RealsenseOpt = False,
    serial: SerialOpt = None,
    recording: RecordingOpt = None,
    ros_camera: RosCameraOpt = None,
    ros_endpoint: RosEndpointOpt = ROUTER,
) -> None:
    """Calibrate the cell camera from a ChArUco board lying on the table at a known pose.

    Writes calibration.json (T_world_camera, the camera's serial and intrinsics, residuals,
    date) for `twin capture --calibration`. Print the board with `twin board`.

    Examples:
        twin calibrate --realsense --board-origin 0.25,0.20,0 --out calibration.json
        twin calibrate --recording board.db3 --board-origin 0.25,0.20,0 --out calibration.json
        twin calibrate --ros-camera /camera --board-origin 0.22,0.45,0 --out calibration.json
    """
    from perception import PerceptionError
    from perception.calibration import save_calibration
    from perception.charuco import (
        board_on_table,
        board_spec,
        calibrate_table,
        table_calibration_record,
    )

    from .sources import read

    x, y, yaw = _floats(board_origin, 3, "--board-origin")
    nx, ny = (int(v) for v in _floats(squares, 2, "--squares"))
    try:
        spec = board_spec((nx, ny), square, marker)
        choice, folders = _sources(rgbd, realsense, serial, recording, ros_camera, ros_endpoint)
        if len(folders) != 1:
            _fail(f"--rgbd {rgbd}: give one scene folder, not {len(folders)}")
        source = read(choice, folders[0])
        board = board_on_table(x, y, math.radians(yaw), table_height + board_thickness)
        result = calibrate_table(source.frames, board, spec)
        cal = table_calibration_record(result, source.frames[0], source.serial)
        save_calibration(cal, out)
    except PerceptionError as err:
        _fail(str(err))
    t = cal.world_T_camera[:3, 3]
    print(
        f"{out}: camera at ({t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}) m in WAIST from "
        f"{cal.frames} frame(s)"
    )
    print(
        f"  spread {cal.residual_mm:.2f} mm / {cal.residual_deg:.3f} deg, reprojection "
        f"{cal.reprojection_px:.2f} px, depth vs board plane "
        + ("n/a" if cal.plane_mm is None else f"{cal.plane_mm:.1f} mm")
    )
    for warning in cal.warnings():
        print(f"warning: {warning}", file=sys.stderr)


@app.command()
def board(
    out: Annotated[Path, typer.Option(help="PNG to write")] = Path("charuco.png"),
    squares: Annotated[str, typer.Option(help="board squares along x,y")] = "7,5",
    square: Annotated[float, typer.Option(help="square side [m]")] = 0.04,
    marker: Annotated[float, typer.Option(help="marker side [m]")] = 0.03,
    dpi: Annotated[int, typer.Option(help="print resolution", min=72, max=2400)] = 300,
) -> None:
    """Write the ChArUco board `twin calibrate` expects, to print at its true size."""
    from perception import PerceptionError
    from perception.charuco import board_spec

    nx, ny = (int(v) for v in _floats(squares, 2, "--squares"))
    try:
        spec = board_spec((nx, ny), square, marker)
    except PerceptionError as err:
        _fail(str(err))
    px = round(square / 0.0254 * dpi)
    from PIL import Image

    from perception.files import replacing

    with replacing(out) as tmp:
        Image.fromarray(spec.image(px)).save(tmp, format="PNG", dpi=(dpi, dpi))
    w, h = spec.size
    print(
        f"{out}: print at {dpi} dpi: {w * 1000:.0f} x {h * 1000:.0f} mm, "
        f"squares {square * 1000:.0f} mm"
    )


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
    network: Annotated[Network, typer.Argument(help="image pairs or safety maps")],
    out: Annotated[
        str,
        typer.Option(
            help="data set folder or fsspec URL such as s3://bucket/fine (a rerun resumes it)"
        ),
    ],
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
    preset: Annotated[Preset, typer.Option(help="image size preset: cpu (128x96) or paper")] = (
        Preset.cpu
    ),
    shard_size: Annotated[int, typer.Option(help="samples per shard")] = 500,
    ray: Annotated[
        bool, typer.Option(help="run each shard as a task of a local Ray instance")
    ] = False,
    ray_address: Annotated[
        str | None,
        typer.Option(help="run each shard as a task of the Ray cluster at this address"),
    ] = None,
) -> None:
    """Generate training data in the twin into resumable NumPy shards (see twin/dataset.py).

    Interrupt at any time: rerunning the same command generates only the missing shards.

    Examples:
        twin dataset approach --set A --out data/A
        twin dataset approach --set B --size 10000 --out data/B --workers 2
        twin dataset approach --set heldout --size 1500 --seed 1 --out data/heldout
        twin dataset approach --set fine --size 20000 --out data/fine
        twin dataset avoid --size 10000 --out data/avoid
        twin dataset approach --set fine --ray --workers 2 --out data/fine
        twin dataset approach --set fine --ray-address ray://head:10001 --out /shared/fine
        twin dataset approach --set fine --ray-address ray://head:10001 --out s3://bucket/fine
    """
    import os

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from .dataset import DEFAULT_SIZES, check_ray, generate, plan
    from .errors import TwinError
    from .shards import location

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
    address = ray_address or ("local" if ray else None)
    try:
        check_ray(address)
        tasks = plan(location(out), chosen, total, seed, width, height, shard_size)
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
        try:
            generate(tasks, n_workers, lambda n: bar.advance(job, n), address)
        except ImportError:
            _fail("--ray: Ray is not installed (pip install -e '.[cluster]')")
        except ConnectionError as err:
            _fail(f"--ray-address {ray_address}: {err}")
        except TwinError as err:  # a worker's store refused its shard
            _fail(str(err))
    kept = math.ceil(total / shard_size) - len(tasks)
    print(f"{out}: {total} samples of set {chosen}; {len(tasks)} shards new, {kept} kept")


def _fail(message: str) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
