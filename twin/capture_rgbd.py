"""``twin perceive`` and ``twin capture`` from frames: perception, its report, then the twin.

Perception's own outputs (``scene.json``, ``overlay.png``, ``perception.json``) are written
first and completely, so when the twin then refuses the scene (a fit touching the robot, an
unreachable target) the user still has the overlay that shows why; the twin's files are then
removed from the folder, so nothing in it describes a different run.
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image

from perception import Scene, scene_from_dict
from perception.calibration import Calibration
from perception.files import replacing, write_json, write_text
from perception.overlay import draw_overlay
from perception.pipeline import Perceived, PerceptionConfig, perceive_frames, shifted
from perception.roles import TargetChoice

from .capture import OUTPUTS, capture
from .cell_camera import robot_mask
from .errors import OptionError, TwinError
from .sources import Source
from .telemetry import NullTelemetry

PERCEPTION_OUTPUTS = ("overlay.png", "perception.json")
#: Without a camera pose, how far the scene may be moved in the table plane so that the robot
#: at its joint state touches none of it and reaches the target, and on what grid [m].
PUSH_LIMIT = 0.30
PUSH_STEP = 0.01
#: How many clear shifts beyond the least one the target's pre-grasp is tried at, and how far
#: apart they lie [m].
GOAL_TRIES = 8
GOAL_SPACING = 0.03


class RGBDCapture(NamedTuple):
    """What one source gave."""

    scene: Scene
    notes: list[str]
    perceived: Perceived


def parse_target(text: str) -> TargetChoice:
    """``colour``, ``largest``, ``index:N`` or ``pixel:U,V`` -> TargetChoice.

    Raises:
        ValueError: anything else.
    """
    kind, _, arg = text.partition(":")
    try:
        if kind in ("colour", "largest") and not arg:
            return TargetChoice(by=kind)
        if kind == "index":
            return TargetChoice(by="index", index=int(arg))
        if kind == "pixel":
            u, v = (float(x) for x in arg.split(","))
            return TargetChoice(by="pixel", pixel=(u, v))
    except ValueError:
        pass
    raise OptionError(f"--target {text!r}: use colour, largest, index:N or pixel:U,V")


def _write_png(path: Path, rgb: np.ndarray) -> None:
    with replacing(path) as tmp:
        Image.fromarray(rgb).save(tmp, format="PNG")


#: Through a calibration, a table tilted more than this in WAIST means the camera has moved.
BUMP_TILT_DEG = 1.5
BUMP = "camera bump"


def bump_evidence(p: Perceived, world_T_camera: np.ndarray) -> list[str]:
    """Notes (starting with BUMP) for what says the calibrated camera is no longer where it was.

    Every table is level in WAIST: seen tilted through the calibration, the camera has turned
    since; and a camera that moved between the frames of one capture has moved.
    """
    up = world_T_camera[:3, :3] @ p.table.normal_cam
    tilt = float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))
    out = []
    if tilt > BUMP_TILT_DEG:
        out.append(
            f"{BUMP}: the table is tilted {tilt:.1f} deg in WAIST through the calibration "
            f"(level within {BUMP_TILT_DEG} deg when it holds): recalibrate"
        )
    out += [
        f"{BUMP}: the camera moved {m.translation_mm:.1f} mm / {m.rotation_deg:.2f} deg during "
        f"the capture (frame {m.frame}): recalibrate"
        for m in p.motions
        if m.moved
    ]
    return out


def perceive_source(
    source: Source,
    out: Path,
    cfg: PerceptionConfig,
    calibration: Calibration | None = None,
    joint_state: dict[str, float] | None = None,
) -> Perceived:
    """Perceive ``source`` and write scene.json, overlay.png and perception.json into ``out``.

    With a camera pose (calibrated, or in the frames), the robot's own pixels are masked
    first: HIRO rendered at ``joint_state`` (home where unset) from that pose.
    """
    frame = source.frames[0]
    notes: list[str] = []
    pose = None
    if calibration is not None:
        calibration.check_camera(frame.camera, source.origin, source.serial)
        pose = calibration.world_T_camera
    elif frame.camera.T_world_camera is not None:
        pose = np.asarray(frame.camera.T_world_camera)
    exclude = None
    if pose is not None:
        exclude = robot_mask(frame.depth, frame.camera, pose, joint_state)
        if exclude.any():
            notes.append(f"self-filter: {int(exclude.sum())} pixels of the robot left out")
    p = perceive_frames(source.frames, cfg, source.origin, pose, exclude)
    if pose is None:
        p = _clear_of_robot(p, joint_state)
    if calibration is not None:
        notes.extend(bump_evidence(p, pose))
    p.notes.extend(notes)
    out.mkdir(parents=True, exist_ok=True)
    _write_png(out / "overlay.png", draw_overlay(p))
    report = {
        "source": source.origin,
        "serial": source.serial,
        "calibration": None if calibration is None else calibration.method,
        "notes": p.notes,
        "table": {
            "height": p.table.height,
            "center": p.table.center,
            "size": p.table.size,
            "frame_derived_from_nominal_pose": p.table.derived,
        },
        "camera_motion": [
            {
                "frame": m.frame,
                "translation_mm": m.translation_mm,
                "rotation_deg": m.rotation_deg,
                "moved": m.moved,
            }
            for m in p.motions
        ],
        "self_filter_pixels": 0 if exclude is None else int(exclude.sum()),
        "timings_ms": p.timings_ms,
        "date": dt.datetime.now(dt.UTC).isoformat(),
    }
    write_json(out / "perception.json", report)
    write_text(out / "scene.json", p.scene.to_json())
    return p


def _pushed(p: Perceived, dx: float, dy: float) -> Perceived:
    """``p`` with the table, the camera and every object moved ``dx``, ``dy`` in WAIST [m]."""
    table, fits = shifted(p.table, p.fits, np.array([dx, dy]))
    d = p.scene.model_dump(mode="json", exclude_none=True)
    d["table"]["center"] = list(table.center)
    for o in d["objects"]:
        o["position"][0] += dx
        o["position"][1] += dy
    d["camera"]["T_world_camera"] = table.world_T_camera.tolist()
    return p._replace(scene=scene_from_dict(d, p.scene.source or "scene"), table=table, fits=fits)


def shifts(limit: float = PUSH_LIMIT, step: float = PUSH_STEP) -> list[tuple[float, float]]:
    """The grid of table-plane shifts within ``limit``, least first (ties: away from HIRO)."""
    k = round(limit / step)
    grid = [(i * step, j * step) for i in range(-k, k + 1) for j in range(-k, k + 1)]
    grid = [g for g in grid if math.hypot(*g) <= limit + 1e-9]
    return sorted(grid, key=lambda g: (round(math.hypot(*g), 6), -g[0], abs(g[1]), g[1]))


def _clear_of_robot(p: Perceived, joint_state: dict[str, float] | None) -> Perceived:
    """A scene placed without a camera pose, moved until HIRO touches none of it and reaches it.

    The placement is a guess (the target on the nominal centre); HIRO's arms at home hang
    over the table's near half, 10 cm above it, and a tall object guessed under them would
    refuse the whole scene, as would a target whose pre-grasp the neighbours make unreachable.
    The least shift in the table plane up to PUSH_LIMIT (any direction: a wide toy beside
    the target clears the hanging arm sideways, where pushing it away loses the target's
    reach) that leaves the arms clear is found first; the pre-grasp's IK (half a second when
    it fails) is then tried at it and at up to GOAL_TRIES clear shifts beyond, each
    GOAL_SPACING from those tried. The first that reaches the target is taken and noted;
    failing all, the least clear one, and the twin names why the target is out of reach; if
    no shift clears the arms, the scene stays and the twin names the contact.
    """
    from .goal import goal_pose
    from .kinematics import ArmKinematics
    from .world import World

    tried: list[tuple[float, float]] = []
    first = None
    for dx, dy in shifts():
        if any(math.hypot(dx - a, dy - b) < GOAL_SPACING for a, b in tried):
            continue
        moved = _pushed(p, dx, dy) if (dx, dy) != (0.0, 0.0) else p
        try:
            world = World(moved.scene)
        except TwinError:
            return p
        if joint_state:
            world.set_joint_state(joint_state)
        if world.robot_contacts():
            continue
        first = first or (dx, dy, moved)
        tried.append((dx, dy))
        try:
            goal_pose(world, ArmKinematics(locked=world.data.qpos.copy()))
        except TwinError:
            if len(tried) > GOAL_TRIES:
                break
            continue
        first = (dx, dy, moved)
        break
    if first is None:
        return p
    dx, dy, moved = first
    if (dx, dy) != (0.0, 0.0):
        moved.notes.append(
            f"moved {dx * 1000:+.0f} mm in x, {dy * 1000:+.0f} mm in y, clear of HIRO's arms "
            "(no camera pose: the placement is a guess)"
        )
    return moved


def capture_source(
    source: Source,
    out: Path,
    width: int,
    height: int,
    joint_state: dict[str, float] | None,
    cfg: PerceptionConfig,
    calibration: Calibration | None = None,
    telemetry: NullTelemetry | None = None,
) -> RGBDCapture:
    """Perceive ``source`` into ``out``, then capture its twin there.

    Raises:
        perception.PerceptionError: perception failed; nothing was written.
        twin.errors.TwinError: the twin refused the scene; ``out`` holds perception's outputs
            only, and the message says which object and why.
    """
    p = perceive_source(source, out, cfg, calibration, joint_state)
    tel = telemetry or NullTelemetry()
    tel.rgbd(p.frame.color, p.frame.depth, p.frame.K, p.table.world_T_camera)
    try:
        capture(p.scene, out, width, height, joint_state, tel, origin=source.origin)
    except TwinError as err:
        for name in OUTPUTS:
            if name != "scene.json":
                (out / name).unlink(missing_ok=True)
        raise type(err)(f"{err} (perception's overlay: {out / 'overlay.png'})") from None
    return RGBDCapture(p.scene, p.notes, p)


def clear_perception_outputs(out: Path) -> None:
    """Remove a previous RGBD capture's report from ``out`` (a --scene capture has none)."""
    for name in PERCEPTION_OUTPUTS:
        (out / name).unlink(missing_ok=True)


def scene_summary(scene: Scene) -> str:
    """``target=box, obstacle_0=cylinder`` for the command's output."""
    return ", ".join(f"{o.id}={o.kind}" for o in scene.objects)
