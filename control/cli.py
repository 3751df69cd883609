"""The ``control`` command line: the servo loop and its evaluation."""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from drivers.base import DriverKind
from twin.choices import Network, Preset
from twin.examples import EXAMPLE_SCENE, TARGET_ONLY_SCENE

from .choices import Device, PolicyName, Precision, Task

app = typer.Typer(
    help="Visual servoing in the twin: goal pose, kinematics and (later) the servo loop.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click errors: one "Error: ..." line naming the option
)

#: Options the servo, pick, evaluation and calibration commands share.
DriverOpt = Annotated[
    DriverKind,
    typer.Option(help="mock (embedded, or --connect), hiro or sim (`cell serve`; with --connect)"),
]
PolicyOpt = Annotated[
    PolicyName,
    typer.Option(help="where v_g and G come from: learned (the networks), oracle or ibvs"),
]
SceneOpt = Annotated[Path, typer.Option(help="scene.json of the table")]

ModelOpt = Annotated[Path | None, typer.Option(help="learned: folder of approach/avoid networks")]
ConnectOpt = Annotated[
    str | None,
    typer.Option(help="endpoint of a running `drivers serve` (default: start one embedded)"),
]
UserOpt = Annotated[
    str | None, typer.Option(help="zenoh login (password from $TWINSERVO_ZENOH_PASSWORD)")
]
DeviceOpt = Annotated[
    Device, typer.Option(help="learned: where the networks run (cuda: PyTorch on the GPU)")
]
DistroOpt = Annotated[
    str, typer.Option(help="ROS 2 distro of the bus's keys: the driver's --distro")
]


@app.callback()
def main() -> None:
    """Visual servoing in the twin."""


@app.command()
def goal(
    scene: Annotated[Path, typer.Option(help="scene.json of the table")] = EXAMPLE_SCENE,
) -> None:
    """Print the pre-grasp goal of a scene: camera pose and left-arm joint angles.

    Examples:
        control goal --scene runs/cap/scene.json
    """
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
        _fail(str(err))
    np.set_printoptions(precision=4, suppress=True)
    print("camera pose (WAIST frame, MuJoCo camera axes):")
    print(result.camera_pose)
    for name, q in zip(ARM_JOINTS, result.q, strict=True):
        print(f"{name}: {q:+.5f} rad ({np.degrees(q):+.2f} deg)")


@app.command()
def servo(
    driver: DriverOpt = DriverKind.mock,
    scene: SceneOpt = TARGET_ONLY_SCENE,
    policy: PolicyOpt = PolicyName.learned,
    model: ModelOpt = None,
    device: DeviceOpt = Device.cpu,
    connect: ConnectOpt = None,
    seed: Annotated[
        int | None,
        typer.Option(help="embedded mock: start at a random Range 1 pose (default: its centre)"),
    ] = None,
    out: Annotated[Path, typer.Option(help="run folder")] = Path("runs/servo"),
    max_iterations: Annotated[int, typer.Option(help="step limit")] = 100,
    record: Annotated[
        Path | None, typer.Option(help="also record the bus traffic to this .mcap file")
    ] = None,
    user: UserOpt = None,
    distro: DistroOpt = "jazzy",
    rerun: Annotated[
        str, typer.Option(help="telemetry: save (OUT/servo.rrd), FILE.rrd, serve, spawn or off")
    ] = "save",
) -> None:
    """Servo the left hand to the pre-grasp pose over zenoh and write a run folder.

    Without --connect a mock driver runs embedded on a free loopback port, its arm starting at
    the centre of the paper's Range 1 (150 mm above the target) or, with --seed, at a random
    Range 1 pose; with --connect, the loop drives whatever `drivers serve` listens there,
    starting from its current joint state (the networks were trained on Range 1 starts: from
    elsewhere, use `control pick`, which approaches first).
    Exits 0 on convergence, 1 when the run stopped (contact, infeasible QP, step limit, driver
    lost), 2 on bad input, 130 on Ctrl-C or SIGTERM (the arm told to hold, the run folder
    written with the iterations so far).

    Examples:
        control servo --driver mock
        control servo --driver mock --seed 3
        drivers serve --driver mock & control servo --driver mock --connect tcp/127.0.0.1:7447
    """
    import numpy as np

    from drivers.errors import DriverError
    from perception import PerceptionError
    from twin.errors import TwinError
    from twin.telemetry import TelemetryError

    from .checkpoint import SHIPPED
    from .launch import servo_run
    from .servo import ServoStatus

    _check_driver_option(driver, connect)
    if connect is not None and seed is not None:
        _fail("--seed picks the embedded mock's start; a connected driver starts where it is")
    bus = _bus(connect, user, distro)
    config, make_policy = _policy(policy, model, device, max_iterations=max_iterations)
    extra = {
        "policy": policy,
        "model": str(model or SHIPPED) if policy == "learned" else None,
        "seed": seed,
        "record": str(record) if record else None,
    }
    run = _run(scene, out, driver, connect, bus, config, make_policy, rerun, extra)

    def progress(t) -> None:
        ms = t.render_ms + t.policy_ms + t.qp_ms + t.io_ms
        print(
            f"iter {t.iteration:3d}  error {np.linalg.norm(t.error_mm):8.3f} mm "
            f"{np.linalg.norm(t.error_deg):6.3f} deg  step {t.step_mm:7.3f} mm  {ms:5.1f} ms",
            flush=True,
        )

    _interruptible()
    try:
        result, rrd = servo_run(run, seed, record, progress)
    except (PerceptionError, TwinError, TelemetryError, DriverError) as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _stop("interrupted while the arm was not moving", 130)
    last = result.ticks[-1] if result.ticks else None
    if last is not None:
        print(
            f"{result.status}: {result.reason}; final error "
            f"{np.linalg.norm(last.error_mm):.3f} mm / {np.linalg.norm(last.error_deg):.3f} deg"
        )
    print(f"run folder: {out}")
    if rrd is not None:
        print(f"telemetry: {rrd} (open with: rerun {rrd})")
    if result.status != ServoStatus.converged:
        _stop(result.reason, 130 if result.status == ServoStatus.interrupted else 1)


@app.command()
def pick(
    driver: DriverOpt = DriverKind.mock,
    scene: SceneOpt = TARGET_ONLY_SCENE,
    policy: PolicyOpt = PolicyName.learned,
    model: ModelOpt = None,
    device: DeviceOpt = Device.cpu,
    connect: ConnectOpt = None,
    out: Annotated[Path, typer.Option(help="run folder")] = Path("runs/pick"),
    effort: Annotated[
        float, typer.Option(min=1, max=100, help="hand effort of the close [%]")
    ] = 60.0,  # control.grasp.GRASP_EFFORT
    open_hand: Annotated[
        bool,
        typer.Option(
            "--open-hand", help="open the hand at the start even when it may hold something"
        ),
    ] = False,
    user: UserOpt = None,
    distro: DistroOpt = "jazzy",
    rerun: Annotated[
        str, typer.Option(help="telemetry: save (OUT/pick.rrd), FILE.rrd, serve, spawn or off")
    ] = "save",
    place: Annotated[
        str | None,
        typer.Option(help="then put it down at X,Y[,YAW] (m, m, deg): one pick-and-place cycle"),
    ] = None,
) -> None:
    """Pick the target: approach from the arm's pose, servo, descend, close, lift 50 mm, hold.

    With --place X,Y[,YAW] the grasped target is then carried there, set down, let go and the
    hand lifted clear (as `control place`); OUT/scene.json is the twin's scene with it there.

    Without --connect a mock driver runs embedded on a free loopback port, its arm at HIRO's
    home pose (goInitial); with --connect, the pick starts from the connected arm's joint
    state. The twin's physics copy predicts the grasp before the hand closes; that prediction
    is the verdict. The hand opens first; fingers resting short of both stops may hold
    something (the last pick's object), so then the pick sends nothing and stops, unless
    --open-hand. Exits 0 on a predicted grasp, 1 when the pick stopped (hand occupied,
    approach blocked, servo stopped, grasp slipped, driver lost), 2 on bad input, 130 on
    Ctrl-C or SIGTERM (the arm told to hold, the run folder written with every step so far).

    Examples:
        control pick --driver mock
        control pick --driver mock --scene runs/cap/scene.json --out runs/p1
        drivers serve --driver mock & control pick --driver mock --connect tcp/127.0.0.1:7447
    """
    import numpy as np

    from drivers.errors import DriverError
    from perception import PerceptionError
    from twin.errors import TwinError
    from twin.telemetry import TelemetryError

    from .launch import pick_run
    from .pick import PickStatus

    _check_driver_option(driver, connect)
    at = None if place is None else [_place_at(place, "--place")]
    bus = _bus(connect, user, distro)
    config, make_policy = _policy(policy, model, device)
    extra = {"policy": policy, "connect": connect, "effort": effort, "place": place}
    run = _run(scene, out, driver, connect, bus, config, make_policy, rerun, extra)

    def progress(t) -> None:
        print(
            f"servo {t.iteration:3d}  error {np.linalg.norm(t.error_mm):8.3f} mm "
            f"{np.linalg.norm(t.error_deg):6.3f} deg",
            flush=True,
        )

    _interruptible()
    try:
        result, placed = pick_run(run, effort, print, progress, open_hand, at)
    except (PerceptionError, TwinError, TelemetryError, DriverError) as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _stop("interrupted while the arm was not moving", 130)
    print(
        f"{result.status}: {result.reason}; robot time {result.robot_seconds:.1f} s "
        f"(wall {result.wall_seconds:.1f} s)"
    )
    if placed is not None:
        print(
            f"{placed.status}: {placed.reason}; robot time {placed.robot_seconds:.1f} s "
            f"(wall {placed.wall_seconds:.1f} s)"
        )
    print(f"run folder: {out}")
    if result.status != PickStatus.grasped:
        _stop(result.reason, 130 if result.status == PickStatus.interrupted else 1)
    if placed is not None and placed.status != "placed":
        _stop(placed.reason, 2 if placed.status == "place-blocked" else 1)


@app.command()
def place(
    at: Annotated[
        str,
        typer.Option(help="X,Y[,YAW]: where the object goes, YAW its longer side (m, m, deg)"),
    ],
    connect: Annotated[str, typer.Option(help="endpoint of the running driver (its hand holds)")],
    driver: DriverOpt = DriverKind.mock,
    scene: SceneOpt = TARGET_ONLY_SCENE,
    out: Annotated[Path, typer.Option(help="run folder")] = Path("runs/place"),
    user: UserOpt = None,
    distro: DistroOpt = "jazzy",
) -> None:
    """Put what the hand holds down at X,Y[,YAW] on the table, open, lift clear.

    The hand holds the target of --scene (the scene its pick was made in) as the pick's lift
    left it. Before anything moves the twin checks the pose (on the table, 10 mm clear of every
    other object), the way there with the object in the hand, the line down and the lift
    clear, and its physics lets go of the object there: it must stand. YAW is where a box's
    longer side points, from the x axis; without it the object keeps the yaw it has.
    OUT/scene.json is the scene with the object where it was put. Exits 0 when placed, 2 on
    bad input or a refused pose (nothing moved), 1 when a place stopped.

    Examples:
        control place --connect tcp/127.0.0.1:7447 --scene runs/cap/scene.json --at 0.40,-0.05
        control place --connect tcp/127.0.0.1:7447 --at 0.40,-0.05,90 --out runs/place
    """
    from drivers.errors import DriverError
    from perception import PerceptionError
    from twin.errors import TwinError

    from .config import ServoConfig
    from .launch import place_run

    _check_driver_option(driver, connect)
    where = _place_at(at, "--at")
    bus = _bus(connect, user, distro)
    config = ServoConfig.for_policy("learned")
    run = _run(scene, out, driver, connect, bus, config, None, "off", {"at": at})
    _interruptible()
    try:
        result = place_run(run, where, print)
    except (PerceptionError, TwinError, DriverError) as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _stop("interrupted", 130)
    print(
        f"{result.status}: {result.reason}; robot time {result.robot_seconds:.1f} s "
        f"(wall {result.wall_seconds:.1f} s)"
    )
    print(f"run folder: {out}")
    if result.status != "placed":
        _stop(result.reason, 2 if result.status == "place-blocked" else 1)


@app.command()
def home(
    connect: Annotated[str, typer.Option(help="endpoint of the running driver")],
    driver: DriverOpt = DriverKind.mock,
    scene: SceneOpt = TARGET_ONLY_SCENE,
    out: Annotated[Path, typer.Option(help="run folder (home.json)")] = Path("runs/home"),
    user: UserOpt = None,
    distro: DistroOpt = "jazzy",
) -> None:
    """Bring the arm back to goInitial by a path the twin of --scene finds collision-free.

    Exits 0 at home, 1 when no path was found or the arm stopped, 2 on bad input.

    Examples:
        control home --connect tcp/127.0.0.1:7447 --scene runs/place/scene.json
    """
    from drivers.errors import DriverError
    from perception import PerceptionError
    from twin.errors import TwinError

    from .config import ServoConfig
    from .launch import home_run

    _check_driver_option(driver, connect)
    bus = _bus(connect, user, distro)
    config = ServoConfig.for_policy("learned")
    run = _run(scene, out, driver, connect, bus, config, None, "off", {})
    _interruptible()
    try:
        result = home_run(run)
    except (PerceptionError, TwinError, DriverError) as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _stop("interrupted", 130)
    print(f"{result.status}: {result.reason}; robot time {result.robot_seconds:.1f} s")
    if result.status != "home":
        _stop(result.reason, 1)


@app.command()
def clear(
    connect: Annotated[str, typer.Option(help="endpoint of the running driver")],
    driver: DriverOpt = DriverKind.mock,
    drop: Annotated[
        str, typer.Option(help="X,Y: the drop zone's centre (a 3 x 2 grid of slots 110 mm apart)")
    ] = "0.40,0.30",
    scene: SceneOpt = TARGET_ONLY_SCENE,
    ros_camera: Annotated[
        str | None, typer.Option(help="look again between picks: realsense-ros's namespace")
    ] = None,
    ros_endpoint: Annotated[
        str, typer.Option(help="--ros-camera: the zenoh router (rmw_zenohd, cell serve)")
    ] = "tcp/127.0.0.1:7447",
    realsense: Annotated[
        bool, typer.Option("--realsense", help="look again between picks: a RealSense")
    ] = False,
    calibration: Annotated[
        Path | None, typer.Option(help="the camera's calibration (twin calibrate)")
    ] = None,
    out: Annotated[Path, typer.Option(help="run folder (clear.json, a folder per round)")] = (
        Path("runs/clear")
    ),
    user: UserOpt = None,
    distro: DistroOpt = "jazzy",
) -> None:
    """Pick every object the hand can take, in turn, and put it in the drop zone.

    With a camera (--ros-camera or --realsense, and --calibration) the table is perceived again
    before every pick, the arm at home: what moved and what is left is what the camera sees.
    Without one the twin of --scene is cleared blind, each place carrying its object over.
    Each round the objects outside the drop zone are tried in the twin (the hand can take it,
    its pre-grasp reachable, its grasp clear of its neighbours) and the least obstructed goes
    first. It ends with what it placed and what it left and why (OUT/clear.json). Exits 0
    when nothing is left, 1 when something is, 2 on bad input.

    Examples:
        control clear --driver sim --connect tcp/127.0.0.1:7447 --ros-camera /camera
            --ros-endpoint tcp/127.0.0.1:7447 --calibration calibration.json --drop 0.40,0.30
        control clear --connect tcp/127.0.0.1:7447 --scene runs/cap/scene.json
    """
    from drivers.errors import DriverError
    from perception import PerceptionError
    from twin.errors import TwinError

    from .config import ServoConfig
    from .launch import camera_look, clear_run

    _check_driver_option(driver, connect)
    x, y, _ = _place_at(drop, "--drop")
    if ros_camera is not None and realsense:
        _fail("give at most one of --ros-camera, --realsense")
    bus = _bus(connect, user, distro)
    config = ServoConfig.for_policy("learned")
    _, make_policy = _policy(PolicyName.learned, None, Device.cpu)
    run = _run(scene, out, driver, connect, bus, config, make_policy, "off", {"drop": drop})
    _interruptible()
    try:
        look = None
        if ros_camera is not None or realsense:
            look = camera_look(ros_camera, ros_endpoint, realsense, calibration)
        result = clear_run(run, (x, y), look, print)
    except (PerceptionError, TwinError, DriverError) as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _stop("interrupted", 130)
    print(f"placed {len(result.placed)}: {', '.join(result.placed) or 'nothing'}")
    for left in result.left:
        print(f"left {left.id} at {left.position[0]:.3f}, {left.position[1]:.3f}: {left.reason}")
    print(f"run folder: {out}")
    if result.left:
        raise typer.Exit(1)


def _place_at(text: str, option: str) -> tuple[float, float, float | None]:
    """X,Y[,YAW] (m, m, deg) as metres and radians; bad input exits 2 naming ``option``."""
    import math

    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        _fail(f"{option} {text}: give X,Y[,YAW] as numbers (m, m, deg)")
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        _fail(f"{option} {text}: give X,Y[,YAW] as finite numbers (m, m, deg)")
    return values[0], values[1], math.radians(values[2]) if len(values) == 3 else None


@app.command(name="calibrate-hand")
def calibrate_hand_command(
    connect: Annotated[str, typer.Option(help="endpoint of the running `drivers serve`")],
    out: Annotated[Path, typer.Option(help="calibration.json to write")],
    driver: Annotated[DriverKind, typer.Option(help="what the driver drives")] = DriverKind.hiro,
    serial: Annotated[str | None, typer.Option(help="the RealSense (default: the first)")] = None,
    scene: Annotated[
        Path, typer.Option(help="scene.json of what is on the table (for collision-free moves)")
    ] = TARGET_ONLY_SCENE,
    poses: Annotated[int, typer.Option(min=10, help="joint states to visit")] = 15,
    squares: Annotated[str, typer.Option(help="board squares along x,y")] = "5,4",
    square: Annotated[float, typer.Option(help="square side [m]")] = 0.03,
    marker: Annotated[float, typer.Option(help="marker side [m]")] = 0.022,
    user: UserOpt = None,
    distro: DistroOpt = "jazzy",
) -> None:
    """Calibrate the cell camera eye-to-hand: the ChArUco board on HIRO's left hand.

    Fix the board (`twin board --squares 5,4 --square 0.03 --marker 0.022` prints it) to the
    hand facing the camera, jog the arm so the camera sees all of it, then run this: the arm
    visits POSES joint states near there (collision-free in the twin, through the safety
    layer), the camera's board pose and the measured joint state are paired at each, and the
    camera's pose in WAIST is solved with a residual per pose. Writes calibration.json for
    `twin capture --calibration`.

    Examples:
        control calibrate-hand --connect tcp/127.0.0.1:7447 --out calibration.json
    """
    from drivers.client import BusDriver
    from drivers.errors import DriverError
    from perception import PerceptionError, load_scene
    from perception.calibration import save_calibration
    from perception.charuco import BoardSpec
    from perception.realsense import read_live
    from twin.errors import TwinError
    from twin.world import World

    from .calibrate_hand import calibrate_hand, hand_calibration_record
    from .launch import check_kind
    from .session import match_robot

    try:
        nx, ny = (int(v) for v in squares.split(","))
        board = BoardSpec(squares=(nx, ny), square=square, marker=marker)
    except ValueError as err:
        _fail(f"--squares {squares!r} / board: {err}")
    bus = _bus(connect, user, distro)
    serials: list[str | None] = []
    _interruptible()

    def grab():
        frame, sn = read_live(serial)
        serials.append(sn)
        return frame

    try:
        world = World(load_scene(scene))
        with BusDriver(bus) as arm:
            check_kind(driver, arm)
            kin = match_robot(world, arm)
            result, records, frame = calibrate_hand(arm, world, kin, grab, board, poses, say=print)
        cal = hand_calibration_record(result, records, frame, serials[-1] if serials else None)
        save_calibration(cal, out)
    except (PerceptionError, TwinError, DriverError) as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _stop(f"stopped by the user: {out} not written; the driver holds the arm as we leave", 130)
    t = cal.world_T_camera[:3, 3]
    print(
        f"{out}: camera at ({t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}) m in WAIST from {cal.frames} poses"
    )
    for i, (mm, deg) in enumerate(cal.per_pose, start=1):
        print(f"  pose {i:2d}: {mm:.2f} mm / {deg:.3f} deg")
    for warning in cal.warnings():
        print(f"warning: {warning}", file=sys.stderr)


@app.command()
def evaluate(
    sessions: Annotated[int, typer.Option(min=1, help="number of servo sessions")] = 40,
    seed: Annotated[int, typer.Option(help="seed of the scenes and starts")] = 0,
    policy: PolicyOpt = PolicyName.learned,
    model: ModelOpt = None,
    device: DeviceOpt = Device.cpu,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the results here")] = None,
    over_zenoh: Annotated[
        bool, typer.Option(help="serve each session's mock arm on loopback and drive it over zenoh")
    ] = False,
    task: Annotated[
        Task, typer.Option(help="servo (from Range 1 starts) or pick (from home, grasp in physics)")
    ] = Task.servo,
    perception_error: Annotated[
        str,
        typer.Option(
            help="pick: MM,DEG the physics world's objects are off the twin's (default: the "
            "perception benchmark's worst fixture error, 2.7 mm / 1.2 deg, rounded up)"
        ),
    ] = "3,1.2",
    world: Annotated[
        str,
        typer.Option(
            help="pick: twin (the twin's physics judges) or sim (each session a fresh "
            "`cell serve` world, calibrated, perceived and picked over the bus; the world judges)"
        ),
    ] = "twin",
) -> None:
    """Run the evaluation protocol and print the paper's Table 1 beside ours.

    Examples:
        control evaluate --sessions 40 --seed 0
        control evaluate --sessions 10 --json runs/eval.json
        control evaluate --sessions 40 --policy oracle --over-zenoh
        control evaluate --task pick --sessions 40 --seed 0 --perception-error 0,0
        control evaluate --task pick --world sim --sessions 10 --seed 100 --json runs/sim.json
    """
    import math

    if world not in ("twin", "sim"):
        _fail(f"--world {world!r}: expected twin or sim")
    if world == "sim":
        if task != "pick":
            _fail("--world sim: only --task pick is judged by the simulated cell")
        _evaluate_sim(sessions, seed, json_out)
        return

    from perception.files import write_json
    from twin.errors import TwinError

    from .checkpoint import SHIPPED
    from .evaluate import evaluate as run_evaluation
    from .evaluate import table

    try:
        error = tuple(float(v) for v in perception_error.split(","))
        if len(error) != 2 or min(error) < 0 or not all(math.isfinite(v) for v in error):
            raise ValueError
    except ValueError:
        _fail(f"--perception-error {perception_error!r}: expected MM,DEG, both >= 0")
    config, make_policy = _policy(policy, model, device)

    def progress(r: dict) -> None:
        line = (
            f"session {r['session']:3d}: {r['status']:<10} {r['obstacles']} obstacles, "
            f"{r['iterations']:3d} iterations, {r['ms_per_iteration']:.1f} ms/iteration"
        )
        if task == "pick":
            line += f", pick {r['pick_status']}: {r['reason']}"
        print(line, flush=True)

    try:
        result = run_evaluation(
            sessions, seed, config, progress, make_policy, over_zenoh, task, error
        )
    except TwinError as err:
        _fail(str(err))
    print(table(result["summary"], policy))
    if task == "pick":
        s = result["summary"]
        print(
            f"pick from home at perception error {error[0]:g} mm / {error[1]:g} deg: grasped "
            f"{s['grasped']}/{s['sessions']} (paper, real robot: 20/20), approach collisions "
            f"{s['approach_collisions']}, robot time median {s['pick_seconds_median']:.1f} s, "
            f"compute the arm waits for {s['compute_seconds_median']:.2f} s"
        )
    if json_out is not None:
        write_json(
            json_out,
            {
                "policy": policy,
                "model": str(model or SHIPPED) if policy == "learned" else None,
                "seed": seed,
                "over_zenoh": over_zenoh,
                "task": task,
                "config": config.model_dump(),
                **result,
            },
        )
        print(f"wrote {json_out}")


def _evaluate_sim(sessions: int, seed: int, json_out: Path | None) -> None:
    """`control evaluate --task pick --world sim`: print each session and the world's summary."""
    from perception.files import write_json

    from .sim_evaluate import evaluate as run_sim

    def progress(r: dict) -> None:
        rose = f", the world's target rose {r['rose_mm']:.1f} mm" if "rose_mm" in r else ""
        print(f"session seed {r['seed']}: {r['status']}{rose}: {r['reason']}", flush=True)

    result = run_sim(sessions, seed, progress)
    s = result["summary"]

    def num(key: str, digits: int) -> str:
        return "-" if s[key] is None else f"{s[key]:.{digits}f}"

    print(
        f"sim cell, {s['sessions']} sessions: grasped {s['grasped']} (the world's target rose "
        f">= 45 mm), collisions {s['collisions']}, missed {s['missed']} "
        f"({s['missed_detected']} detected by the stack), "
        f"false alarms {s['false_alarms']}, "
        f"calibration median {num('calibration_error_mm', 2)} mm / "
        f"{num('calibration_error_deg', 3)} deg, pick median {num('pick_seconds_median', 1)} s, "
        f"compute the arm waits for {num('compute_seconds_median', 2)} s"
    )
    if json_out is not None:
        write_json(json_out, {"world": "sim", "seed": seed, **result})
        print(f"wrote {json_out}")


@app.command()
def train(
    network: Annotated[Network, typer.Argument(help="CNN_approach or CNN_avoid")],
    data: Annotated[
        list[str], typer.Option(help="data set folder or fsspec URL; repeat for several")
    ],
    out: Annotated[Path | None, typer.Option(help="output folder")] = None,
    preset: Annotated[Preset, typer.Option(help="network size")] = Preset.cpu,
    epochs: Annotated[int, typer.Option(help="passes over the training data")] = 20,
    batch_size: Annotated[int, typer.Option(help="samples per step")] = 64,
    lr: Annotated[float, typer.Option(help="peak learning rate (warm-up, then cosine)")] = 1e-3,
    val_fraction: Annotated[float, typer.Option(help="share of shards held out")] = 0.1,
    limit: Annotated[
        int | None, typer.Option(help="train on at most this many samples (data-size curve)")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of initial weights and batch order")] = 0,
    restart: Annotated[
        bool, typer.Option(help="discard a checkpoint in OUT instead of resuming it")
    ] = False,
    init: Annotated[
        Path | None, typer.Option(help="model folder to start from (fine-tuning)")
    ] = None,
    swap: Annotated[
        bool,
        typer.Option(help="approach: also train on pairs reversed (2 → 1, the inverse Δx)"),
    ] = False,
    precision: Annotated[
        Precision,
        typer.Option(
            help="bfloat16: the steps' arithmetic in bfloat16 (about 2x faster on a CPU with "
            "bfloat16 units, about 12x slower on one without); auto: bfloat16 where the device "
            "has them; the weights, validation and the exported model stay float32"
        ),
    ] = Precision.float32,
    nproc: Annotated[
        int,
        typer.Option(
            help="training processes on this host (torch distributed: gloo on CPU, nccl on "
            "CUDA); the global batch and schedule do not change; under torchrun: its ranks"
        ),
    ] = 1,
    device: Annotated[Device, typer.Option(help="where the steps run")] = Device.cpu,
) -> None:
    """Train a network on `twin dataset` data; rerun the same command to resume.

    Writes OUT/<network>.safetensors + .json (the best epoch), a checkpoint after every epoch
    and OUT/curve.png. Validation error is printed in mm and degrees (approach) or as the
    MSE of G_n (avoid).

    Examples:
        control train approach --data data/A --data data/B --data data/C --out runs/train/approach
        control train avoid --data data/avoid --epochs 15 --out runs/train/avoid
        control train approach --data data/A --limit 6500 --out runs/curve/6500
        control train approach --data data/fine --init control/weights/cpu --out runs/train/fine
        control train approach --data data/fine --init runs/train/fine --swap --out runs/train/s
        control train approach --data data/A --nproc 2 --out runs/train/ddp
    """
    import functools
    import os

    import torch
    from pydantic import ValidationError

    from twin.errors import TwinError
    from twin.shards import location

    from .distributed import from_environment, spawn
    from .train_job import run
    from .training import TrainConfig, has_bfloat16_units, resolved_precision

    if precision == Precision.bfloat16 and not has_bfloat16_units(device.value):
        print(
            f"warning: --precision bfloat16 on a {device.value} without bfloat16 units is "
            "emulated, about 12x slower than float32 (--precision auto takes float32 here)",
            file=sys.stderr,
        )
    try:
        config = TrainConfig(
            task=network,
            data=[str(location(d)) for d in data],
            preset=preset,
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            val_fraction=val_fraction,
            limit=limit,
            seed=seed,
            init=None if init is None else str(init),
            swap=swap,
            precision=resolved_precision(precision, device.value),
        )
    except ValidationError as err:
        e = err.errors()[0]
        name = "-".join(str(x) for x in e["loc"]).replace("_", "-")
        _fail(f"--{name}: {e['msg']}" if name else e["msg"].removeprefix("Value error, "))
    except TwinError as err:
        _fail(f"--data {err}")
    if nproc < 1:
        _fail(f"--nproc {nproc}: must be at least 1")
    _check_device(device)
    dest = out or Path("runs/train") / network
    job = functools.partial(run, config, dest, not restart, device.value)
    group = from_environment(device.value)
    if group is not None:  # started by torchrun: this process is one rank of its group
        with group:
            job()
    elif nproc > 1:
        from torch.multiprocessing import ProcessExitedException, ProcessRaisedException

        from twin.shards import open_shards

        try:  # said once, not by every rank; a URL is copied to the local cache once
            for folder in data:
                open_shards(location(folder))
        except TwinError as err:
            _fail(str(err))
        try:
            spawn(job, nproc, device.value)
        except ProcessExitedException as err:
            raise typer.Exit(err.exit_code or 1) from None  # the rank printed why
        except ProcessRaisedException as err:
            _fail(f"a training rank failed: {str(err).strip().splitlines()[-1]}")
    else:
        torch.set_num_threads(os.cpu_count() or 1)
        job()


@app.command()
def export(
    approach: Annotated[Path, typer.Option(help="control train output folder of CNN_approach")],
    avoid: Annotated[Path, typer.Option(help="control train output folder of CNN_avoid")],
    out: Annotated[Path, typer.Option(help="model folder to write (replaced as a whole)")],
    fine: Annotated[
        Path | None, typer.Option(help="folder of the CNN_approach fine-tuned near the goal")
    ] = None,
) -> None:
    """Make a model folder (what --model and the shipped control/weights/cpu are) from runs.

    CNN_avoid's weights are stored in float16 (half the size; computed in float32 after
    loading), each run's curve.png is copied beside them, and a MODEL_CARD.md already in OUT
    is kept.

    Examples:
        control export --approach runs/train/approach --avoid runs/train/avoid --out models/m1
    """
    from .checkpoint import CheckpointError
    from .checkpoint import export as write_model

    runs = {"approach": approach, "avoid": avoid}
    if fine is not None:
        runs["approach_fine"] = fine
    try:
        write_model(runs, out)
    except CheckpointError as err:
        _fail(str(err))
    size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
    print(f"wrote {out}: {', '.join(runs)} ({size:.1f} MB)")


def _policy(name: str, model: Path | None, device: Device, **overrides):
    """The policy's servo config and its factory (networks loaded once); bad input exits 2."""
    from .checkpoint import SHIPPED, CheckpointError
    from .config import ServoConfig
    from .policies import policy_factory

    _check_device(device)
    config = ServoConfig.for_policy(name, **overrides)
    try:
        size = (config.width, config.height)
        return config, policy_factory(name, model or SHIPPED, size, device.value)
    except CheckpointError as err:
        _fail(str(err))


def _check_device(device: Device) -> None:
    """A CUDA device must be visible to torch; otherwise exit 2 with one line."""
    import torch

    if device == Device.cuda and not torch.cuda.is_available():
        _fail("--device cuda: no CUDA device is visible to torch")


def _check_driver_option(driver: str, connect: str | None) -> None:
    """--driver names mock, hiro or sim, and only the mock runs embedded; bad input exits 2."""
    if driver == "hiro" and connect is None:
        _fail(
            "--driver hiro: only the mock is embedded; for the robot run "
            "`drivers serve --driver hiro` and pass --connect ENDPOINT"
        )
    if driver == "sim" and connect is None:
        _fail("--driver sim: only the mock is embedded; run `cell serve` and pass --connect")


def _bus(endpoint: str | None, user: str | None, distro: str):
    """The bus to a driver at ``endpoint`` (None: an embedded mock's), logged in as ``user``.

    Its ROS domain is ``ROS_DOMAIN_ID`` when set, as for any ROS 2 node. Exits 2 on a
    ``distro`` the bus does not know or a domain that is not one.
    """
    import os

    from drivers.bus import bus_config

    from .embedded import free_loopback_endpoint

    endpoint = endpoint or free_loopback_endpoint()
    password = os.environ.get("TWINSERVO_ZENOH_PASSWORD") if user else None
    domain = os.environ.get("ROS_DOMAIN_ID", "0").strip() or "0"
    if not domain.isdigit():
        _fail(f"ROS_DOMAIN_ID: {domain!r} is not a domain number (0-232)")
    try:
        return bus_config(
            endpoint=endpoint, user=user, password=password, distro=distro, domain=int(domain)
        )
    except ValueError as err:
        _fail(f"ROS_DOMAIN_ID: {err}" if str(err).startswith("domain") else f"--{err}")


def _run(scene, out, driver, connect, bus, config, make_policy, rerun, extra):
    """The run the options describe (an embedded mock without --connect)."""
    from .launch import Run

    return Run(scene, out, bus, driver, connect is None, config, make_policy, rerun, extra)


def _fail(message: str) -> NoReturn:
    _stop(message, 2)


def _stop(message: str, code: int) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    raise typer.Exit(code)


def _interruptible() -> None:
    """SIGTERM (a supervisor, ``kill``) stops a run as Ctrl-C does, not mid-step without a word.

    Only the first signal stops it: a second one (a supervisor that repeats itself, Ctrl-C
    pressed twice) while the arm is told to hold and the run folder written would cut both
    short, so it is said and ignored. SIGKILL still ends the process at once.
    """
    received = []

    def stop(signum: int, frame: object) -> None:
        received.append(signum)
        if len(received) == 1:
            raise KeyboardInterrupt
        print("stopping: the arm was told to hold; writing the run folder", file=sys.stderr)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


if __name__ == "__main__":
    app()
