"""A servo or a pick run as the command line starts one: bus, driver, telemetry, run folder.

Without an endpoint a mock driver is served on a free loopback port (the embedded demo);
with one, the run drives whatever `drivers serve` listens there, from its measured state.
Either way the loop talks zenoh. The command line only parses options and prints.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from drivers.bus import BusConfig
from drivers.client import BusDriver
from drivers.errors import DriverError
from drivers.limits import LARM_HOME
from drivers.recording import Recorder
from perception import Scene, load_scene
from perception.errors import NothingOnTable
from perception.files import write_json
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS, FINGER_JOINTS
from twin.telemetry import NullTelemetry, telemetry_session
from twin.world import World

from .clear import ClearResult, run_clear
from .config import ServoConfig
from .embedded import embedded_mock
from .grasp import GRASP_EFFORT
from .home import HomeResult, run_home
from .pick import PickResult, PickStatus, run_pick
from .place import PlaceResult, held_in_hand, plan_first, run_place
from .policies.base import Policy
from .run_folder import command_account, write_run
from .servo import Interrupted, ServoLoop, ServoResult
from .session import match_robot, outside_range_1, prepare_session, servo_from
from .telemetry import servo_blueprint
from .tick import Tick

#: Recorded runs go on this long after the last command, so the recording ends with the arm at
#: rest (what a replay of its commands must reach) [s].
RECORD_SETTLE_S = 0.5
#: How long a run waits, once it ends, for the driver's report of its last command [s].
REPORT_WAIT_S = 1.0


@dataclass(frozen=True)
class Run:
    """What a run drives and where it writes.

    Args:
        scene: the scene.json the twin is built from.
        out: the run folder.
        bus: the bus to the driver.
        driver: the kind the connected driver must drive (mock or hiro).
        embedded: serve a mock arm on ``bus`` for the run (no separate driver).
        config: the servo's configuration.
        make_policy: the policy of a goal pose.
        rerun: the telemetry sink (``--rerun``).
        extra: more of config.json (policy, model, ...).
    """

    scene: Path
    out: Path
    bus: BusConfig
    driver: str
    embedded: bool
    config: ServoConfig
    make_policy: Callable[[np.ndarray], Policy]
    rerun: str
    extra: dict

    def summary(self) -> dict:
        """config.json's description of the run (the password left out)."""
        bus = self.bus.model_dump(mode="json", exclude={"password"})
        return {"scene": str(self.scene), "driver": self.driver, **self.extra, "bus": bus}


def check_kind(expected: str, arm: BusDriver) -> None:
    """Refuse to run when the connected driver drives another kind of arm."""
    if arm.kind != expected:
        raise DriverError(
            f"--driver {expected}, but the driver at {arm.cfg.endpoint} drives a {arm.kind} arm"
        )


@contextmanager
def _connected(run: Run, start: np.ndarray | None, record: Path | None) -> Iterator[BusDriver]:
    """The driver over the bus (an embedded mock at ``start`` first), recorded if asked."""
    server = embedded_mock(start, run.bus) if run.embedded else contextlib.nullcontext()
    recorder = Recorder(run.bus, record) if record else contextlib.nullcontext()
    with server, recorder, BusDriver(run.bus) as arm:
        check_kind(run.driver, arm)
        if arm.clock is not None:  # config.json keeps the offset measured at connect
            run.extra["driver_clock"] = arm.clock.as_dict()
        yield arm
        if record:
            time.sleep(RECORD_SETTLE_S)


def servo_run(
    run: Run,
    seed: int | None,
    record: Path | None,
    on_tick: Callable[[Tick], None],
) -> tuple[ServoResult, Path | None]:
    """Servo to the pre-grasp pose and write the run folder; returns the result and the .rrd.

    The embedded mock starts at the centre of Range 1, or at a random Range 1 pose with
    ``seed``; a connected driver's arm starts where it is, with a warning on stderr when that
    is outside the networks' start range.

    Ctrl-C ends the run with status "interrupted", its folder written with the steps so far.

    Raises:
        perception.PerceptionError, twin.errors.TwinError, DriverError: bad input, a refused
            scene or a lost driver; nothing half-written.
        twin.telemetry.TelemetryError: the sink cannot be opened.
    """
    with telemetry_session(run.rerun, run.out, "servo", servo_blueprint) as telemetry:
        world = World(load_scene(run.scene))
        loop, start = None, None
        if run.embedded:
            kin = ArmKinematics(locked=world.data.qpos.copy())
            rng = None if seed is None else np.random.default_rng(seed)
            start, loop = prepare_session(world, kin, run.make_policy, run.config, rng, telemetry)
        try:
            with _connected(run, start, record) as arm:
                if loop is None:
                    loop = _from_the_robot(run, world, arm, telemetry)
                result = _until_stopped(lambda: loop.run(arm, on_tick=on_tick))
                commands = arm.commands_sent, arm.reports(REPORT_WAIT_S)
        finally:
            if loop is not None:
                loop.close()
        write_run(run.out, run.config, run.summary(), result, loop.goal_image, commands=commands)
    return result, telemetry.path


_Result = TypeVar("_Result", ServoResult, PickResult)


def _until_stopped(run_it: Callable[[], _Result]) -> _Result:
    """What ``run_it`` returns, or the result an interruption carries (Ctrl-C, a stop)."""
    try:
        return run_it()
    except Interrupted as stop:
        return stop.result


def _from_the_robot(run: Run, world: World, arm: BusDriver, telemetry: NullTelemetry) -> ServoLoop:
    """The loop from the connected arm's measured state."""
    kin = match_robot(world, arm)
    q0 = arm.read_state()
    loop = servo_from(world, kin, run.make_policy, run.config, q0, telemetry)
    if why := outside_range_1(world, kin, q0, loop.goal_pose):
        print(
            f"warning: the hand is outside the networks' start range (Range 1): {why}; "
            "`control pick` approaches from anywhere",
            file=sys.stderr,
        )
    return loop


#: A place pose: the object's centre [m] and its yaw [rad] (None: the yaw it has).
PlaceAt = tuple[float, float, float | None]


def pick_run(
    run: Run,
    effort: float,
    say: Callable[[str], None],
    on_tick: Callable[[Tick], None],
    open_hand: bool = False,
    place: list[PlaceAt] | None = None,
) -> tuple[PickResult, PlaceResult | None]:
    """The whole pick, and the place at the first of ``place`` the twin accepts; the run folder.

    The folder has the ticks of every phase, ``pick.json`` (with the place's outcome under
    ``place``) and, once placed, ``scene.json``: the twin's scene with the object where it was
    put, for the next pick. The embedded mock starts at HIRO's home pose; a connected arm
    where it is. As in :func:`servo_run`, Ctrl-C ends it "interrupted" with its folder
    written, as does any other stop after the pick began. ``open_hand`` as
    :func:`control.pick.run_pick`'s.

    Raises:
        as :func:`servo_run`.
    """
    with telemetry_session(run.rerun, run.out, "pick", servo_blueprint) as telemetry:
        world = World(load_scene(run.scene))
        loop, ahead = None, _PlaceAhead(world.scene, place)
        try:
            with _connected(run, np.array(LARM_HOME), None) as arm:
                kin = match_robot(world, arm)
                start, loop = prepare_session(
                    world, kin, run.make_policy, run.config, None, telemetry
                )
                result = _until_stopped(
                    lambda: run_pick(
                        world,
                        kin,
                        loop,
                        start,
                        arm,
                        run.config,
                        effort,
                        say=say,
                        on_tick=on_tick,
                        open_hand=open_hand,
                        on_lift=lambda q: ahead.start(kin, q),
                    )
                )
                placed = None
                if place is not None and result.status == PickStatus.grasped:
                    placed = run_place(
                        world, kin, arm, run.config, *place[0], planned=ahead.future, say=say
                    )
                commands = arm.commands_sent, arm.reports(REPORT_WAIT_S)
        finally:
            ahead.close()
            if loop is not None:
                loop.close()
        write_run(
            run.out,
            run.config,
            run.summary(),
            result.servo,
            loop.goal_image,
            result.phases + (placed.phases if placed else []),
            commands,
        )
        verdict = result.verdict._asdict() if result.verdict else None
        write_json(
            run.out / "pick.json",
            {
                "status": result.status,
                "reason": result.reason,
                "robot_seconds": result.robot_seconds,
                "wall_seconds": round(result.wall_seconds, 3),
                "verdict": verdict,
                "commands": command_account(*commands),
                "place": _place_summary(place, placed),
            },
        )
        _write_scene(run.out, placed)
    return result, placed


class _PlaceAhead:
    """The place planned in a thread of its own while the pick's lift and hold run."""

    def __init__(self, scene: Scene, at: list[PlaceAt] | None) -> None:
        self.scene, self.at, self.future = scene, at, None
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="place-plan")

    def start(self, kin: ArmKinematics, q: np.ndarray) -> None:
        """Plan the place from ``q`` (where the lift ends), with a copy of the kinematics."""
        if self.at is None:
            return
        kin = copy.deepcopy(kin)  # the pick's own is not shared across threads
        self.future = self._pool.submit(
            lambda: plan_first(self.scene, kin, q, held_in_hand(self.scene, kin, q), self.at)
        )

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _place_summary(asked: list[PlaceAt] | None, placed: PlaceResult | None) -> dict | None:
    """pick.json's or place.json's account of a place (None when none was asked).

    ``at`` is the pose asked (the first of several), ``put`` where the object went.
    """
    if not asked:
        return None
    x, y, yaw = asked[0]
    about: dict = {"at": [x, y, None if yaw is None else float(np.degrees(yaw))]}
    if placed is None:
        return about | {"status": None, "reason": "not tried: the pick did not grasp"}
    if placed.scene is not None:
        about["put"] = list(placed.scene.target.position[:2])
    return about | {
        "status": placed.status,
        "reason": placed.reason,
        "robot_seconds": placed.robot_seconds,
        "wall_seconds": round(placed.wall_seconds, 3),
    }


def _write_scene(out: Path, placed: PlaceResult | None) -> None:
    """OUT/scene.json: the twin's scene after a place, the object where it was put."""
    if placed is not None and placed.scene is not None:
        write_json(out / "scene.json", placed.scene.model_dump(mode="json"))


def place_run(run: Run, at: PlaceAt, say: Callable[[str], None]) -> PlaceResult:
    """Place what the connected arm's hand holds (the scene's target) at ``at``.

    Writes the run folder: ticks.csv, place.json and, once placed, scene.json.

    Raises:
        as :func:`servo_run`.
    """
    world = World(load_scene(run.scene))
    with _connected(run, None, None) as arm:
        kin = match_robot(world, arm)
        result = run_place(world, kin, arm, run.config, *at, say=say)
        commands = arm.commands_sent, arm.reports(REPORT_WAIT_S)
    write_run(run.out, run.config, run.summary(), None, None, result.phases, commands)
    summary = _place_summary([at], result) or {}
    write_json(run.out / "place.json", summary | {"commands": command_account(*commands)})
    _write_scene(run.out, result)
    return result


def clear_run(
    run: Run,
    drop: tuple[float, float],
    look: Callable[[Path, dict[str, float]], Scene] | None,
    say: Callable[[str], None],
) -> ClearResult:
    """Clear the table into the drop zone; each round's folders and clear.json under OUT.

    ``look`` perceives the table into a folder, the robot masked out at its measured joint
    state (the arm at home); None clears the twin's scene (``run.scene``) blind, each place
    carrying its object over to the next round.

    Raises:
        as :func:`servo_run`.
    """
    with _connected(run, None, None) as arm:
        kin = match_robot(World(load_scene(run.scene)), arm)
    carried = [load_scene(run.scene)]

    def see(k: int) -> Scene:
        if look is None:
            return carried[-1]
        with _connected(run, None, None) as arm:  # the robot as it stands, for the self-filter
            state = dict(zip(ARM_JOINTS, arm.read_state().tolist(), strict=True))
            if (fingers := arm.read_hand()) is not None:
                state |= dict(zip(FINGER_JOINTS, fingers.tolist(), strict=True))
            state |= arm.read_body()
        try:
            return look(run.out / f"{k:02d}" / "look", state)
        except NothingOnTable:
            return carried[0].model_copy(update={"objects": []})

    def pick_place(k: int, scene: Scene, free: list[tuple[float, float]]) -> tuple[bool, str]:
        folder = run.out / f"{k:02d}"
        write_json(folder / "scene.json", scene.model_dump(mode="json"))
        picking = dataclasses.replace(run, scene=folder / "scene.json", out=folder / "pick")
        back = tuple(scene.target.position[:2])  # where it stood: the place of last resort
        poses = [(x, y, None) for x, y in [*free, back]]
        result, placed = pick_run(picking, GRASP_EFFORT, say, lambda _: None, False, poses)
        ok = placed is not None and placed.status == "placed"
        if ok:
            carried.append(placed.scene)
        after = folder / "pick" / "scene.json" if ok else folder / "scene.json"
        home = home_run(dataclasses.replace(run, scene=after, out=folder / "home"))
        if not ok:  # the arm home all the same: the camera looks next
            return False, f"{(placed or result).reason}; {home.reason}"
        if math.dist(placed.scene.target.position[:2], back) < 1e-6:
            return False, f"no drop slot took it ({', '.join(map(str, free))}): put back"
        return home.status == "home", f"{placed.reason}; {home.reason}"

    result = run_clear(see, pick_place, drop, kin, say)
    write_json(
        run.out / "clear.json",
        {
            "drop": list(drop),
            "placed": result.placed,
            "left": [r._asdict() for r in result.left],
            "rounds": result.rounds,
        },
    )
    return result


def camera_look(
    ros_camera: str | None, ros_endpoint: str, realsense: bool, calibration: Path | None
) -> Callable[[Path, dict[str, float]], Scene]:
    """Perception of the camera's next frames into a folder, as ``twin perceive`` does it.

    Raises:
        perception.PerceptionError: the calibration cannot be read.
    """
    from perception.calibration import load_calibration
    from perception.pipeline import PerceptionConfig
    from twin.capture_rgbd import perceive_source
    from twin.sources import SourceChoice, read

    choice = SourceChoice(realsense=realsense, ros_camera=ros_camera, ros_endpoint=ros_endpoint)
    cal = load_calibration(calibration) if calibration is not None else None

    def look(out: Path, joints: dict[str, float]) -> Scene:
        return perceive_source(read(choice), out, PerceptionConfig(), cal, joints).scene

    return look


def home_run(run: Run) -> HomeResult:
    """Bring the connected arm to goInitial, clear of the scene; writes OUT/home.json.

    Raises:
        as :func:`servo_run`.
    """
    world = World(load_scene(run.scene))
    with _connected(run, None, None) as arm:
        kin = match_robot(world, arm)
        result = run_home(world, kin, arm, run.config)
        commands = arm.commands_sent, arm.reports(REPORT_WAIT_S)
    write_json(
        run.out / "home.json",
        result._asdict()
        | {"wall_seconds": round(result.wall_seconds, 3)}
        | {"commands": command_account(*commands)},
    )
    return result
