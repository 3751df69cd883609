"""From RGB-D frames to the scene description the twin spawns.

The frames come from any source (:mod:`perception.rgbd`, :mod:`perception.realsense`). Two
inputs make a real cell usable: the camera's calibrated pose, which puts the table and every
object where they really are in WAIST, and a mask of pixels to leave out, which the caller
makes (the twin renders the robot at its measured joint state from the calibrated camera), so
the robot's own arm never becomes an obstacle. Points outside a workspace box are dropped
before the table is searched, so the floor, the room and furniture cannot win its plane.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import open3d as o3d
from pydantic import BaseModel, ConfigDict, Field

from .cloud import back_project, transform
from .consolidate import separate
from .errors import NothingOnTable, PerceptionError
from .geometry import within, yaw_matrix, yaw_quaternion
from .motion import CameraMotion, fuse, register_sequence
from .objects import CEILING, MAX_HEIGHT, MIN_HEIGHT, fit_objects
from .primitives import Fit
from .rgbd import FrameError, RGBDFrame, load_folder
from .roles import TargetChoice, choose_target, refusal
from .scene import NOMINAL_TABLE, Scene, scene_from_dict
from .table import NoTableError, PoseMismatchError, TablePlane, find_table


class PerceptionConfig(BaseModel):
    """Settings of the perception pipeline."""

    model_config = ConfigDict(extra="forbid")

    nominal_table_center: tuple[float, float] = Field(
        NOMINAL_TABLE.center,
        description="x, y in WAIST [m] on which what stands on the table centres when the "
        "camera pose is unknown",
    )
    nominal_table_height: float = Field(
        NOMINAL_TABLE.height, description="its top's z in WAIST [m]"
    )
    max_range: float = Field(1.6, gt=0, description="depth beyond this is ignored [m]")
    stride: int = Field(2, ge=1, le=8, description="use every n-th pixel row and column")
    max_points: int = Field(
        80_000, ge=10_000, description="the stride grows until the cloud has at most this many"
    )
    workspace: tuple[float, float, float, float, float, float] | None = Field(
        None,
        description="x0 y0 z0 x1 y1 z1 in WAIST [m]: points outside are dropped (needs the "
        "camera pose)",
    )
    target: TargetChoice = TargetChoice()


class Perceived(NamedTuple):
    """Everything perception found in one folder."""

    scene: Scene
    frame: RGBDFrame  # the reference frame
    table: TablePlane
    fits: list[Fit]
    target: int
    motions: list[CameraMotion]
    notes: list[str]
    timings_ms: dict[str, float]


def project(world_points: np.ndarray, frame: RGBDFrame, world_T_camera: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of WAIST points."""
    cam = transform(np.linalg.inv(world_T_camera), np.atleast_2d(world_points))
    uvw = cam @ frame.K.T
    return uvw[:, :2] / uvw[:, 2:3]


def _top_colour(f: Fit, frame: RGBDFrame, world_T_camera: np.ndarray) -> np.ndarray:
    """Mean RGB over a 7x7 grid on the fit's top face (its inner 70 %)."""
    g = np.linspace(-0.35, 0.35, 7)
    gx, gy = np.meshgrid(g * f.size[0], g * f.size[1])
    xy = np.column_stack([gx.ravel(), gy.ravel()]) @ yaw_matrix(f.yaw)[:2, :2].T
    top = np.column_stack([xy + f.center[:2], np.full(len(xy), f.center[2] + f.size[2] / 2)])
    uv = np.round(project(top, frame, world_T_camera)).astype(int)
    h, w = frame.color.shape[:2]
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if not ok.any():
        return np.full(3, np.nan)
    return frame.color[uv[ok, 1], uv[ok, 0]].astype(float).mean(axis=0)


def _scene_dict(
    fits: list[Fit], target: int, table: TablePlane, frame: RGBDFrame, source: str
) -> dict:
    objects = []
    obstacles = 0
    for i, f in enumerate(fits):
        if i == target:
            oid, role = "target", "target"
        else:
            oid, role = f"obstacle_{obstacles}", "obstacle"
            obstacles += 1
        o = {
            "id": oid,
            "kind": f.kind,
            "role": role,
            "position": f.center.tolist(),
            "quaternion": yaw_quaternion(f.yaw),
            "confidence": round(f.confidence, 4),
            "fit": f.made,
        }
        if math.isfinite(f.residual):
            o["residual"] = f.residual
        if f.kind == "box":
            o["size"] = list(f.size)
        else:
            o["radius"], o["height"] = f.size[0] / 2, f.size[2]
        objects.append(o)
    c = frame.camera
    return {
        "table": {
            "height": table.height,
            "center": list(table.center),
            "size": list(table.size),
            "yaw": table.yaw,
        },
        "objects": objects,
        "camera": {
            "width": c.width,
            "height": c.height,
            "fx": c.fx,
            "fy": c.fy,
            "cx": c.cx,
            "cy": c.cy,
            "T_world_camera": table.world_T_camera.tolist(),
        },
        "source": source,
    }


def perceive(folder: Path, cfg: PerceptionConfig | None = None) -> Perceived:
    """Segment, fit and describe the scene of one RGBD folder.

    Raises:
        perception.PerceptionError: unusable input, no table, or no object.
    """
    t0 = time.perf_counter()
    frames = load_folder(folder)
    p = perceive_frames(frames, cfg, str(folder))
    p.timings_ms["load"] = (time.perf_counter() - t0) * 1000 - p.timings_ms["total"]
    p.timings_ms["total"] += p.timings_ms["load"]
    return p


#: A hole in the depth image (one connected region without readings) this share of the frame
#: is warned of: objects inside it are not seen (a lens cap, a shadow, a failed emitter). Real
#: frames lose 20-40 % to range, dark and shiny surfaces and the sensor's border, in pieces.
HOLE_WARNING = 0.4


def _depth_hole(frame: RGBDFrame) -> str | None:
    """A warning naming the frame's largest hole in the depth when it is large, else None."""
    invalid = (~np.isfinite(frame.depth)).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(invalid, connectivity=4)
    share = stats[1:, cv2.CC_STAT_AREA].max(initial=0) / invalid.size
    if share < HOLE_WARNING:
        return None
    return (
        f"warning: {frame.source}: {share:.0%} of the depth image is one region without "
        f"readings ({invalid.mean():.0%} invalid in all): objects there are not seen"
    )


def _distances(frame: RGBDFrame, max_range: float) -> str:
    """The depth seen, for messages where a wrong depth scale is the likely cause."""
    z = frame.depth[np.isfinite(frame.depth)]
    lo, mid, hi = np.percentile(z, [5, 50, 95])
    beyond = float((z >= max_range).mean())
    far = f", {beyond:.0%} beyond max_range {max_range:g} m" if beyond > 0 else ""
    return (
        f"depth seen {lo:.3g}-{hi:.3g} m (5th-95th percentile, median {mid:.3g} m{far}) at "
        f"depth_scale {frame.camera.depth_scale:g} units per metre: a wrong depth_scale "
        "scales every distance"
    )


def _target_at(
    table: TablePlane, fits: list[Fit], target: int, centre: tuple[float, float]
) -> tuple[TablePlane, list[Fit]]:
    """The derived frame and the fits moved in the table plane so the target stands on ``centre``.

    Without a camera pose nothing says where the table is. The table's own centre put at the
    nominal one leaves the objects of a deep or wide table out of the arm's reach, and so does
    the middle of the objects' span on a cell table 0.6 m deep; the target at the nominal
    centre, where the arm reaches it, keeps the pick possible and its neighbours where the
    camera saw them around it.
    """
    return shifted(table, fits, np.asarray(centre) - fits[target].center[:2])


def shifted(table: TablePlane, fits: list[Fit], shift: np.ndarray) -> tuple[TablePlane, list[Fit]]:
    """The table (its frame, the camera's pose in it) and the fits moved ``shift`` (x, y) [m]."""
    shift = np.asarray(shift, dtype=float)
    T = table.world_T_camera.copy()
    T[:2, 3] += shift
    moved = table._replace(world_T_camera=T, center=tuple(float(v) for v in table.center + shift))
    return moved, [f._replace(center=f.center + (*shift, 0.0)) for f in fits]


def _without_the_robot(
    fits: list[Fit], table: TablePlane, frame: RGBDFrame
) -> tuple[list[Fit], list[str]]:
    """The fits less what rises past the ceiling on the robot's half of the table.

    Without a camera pose no robot model filters the robot's own points, and the table frame
    puts the robot behind the table's far edge (low x): an envelope there seen rising past
    the 35 cm ceiling, taller than any object the hand could take, is the robot or its
    mount, not an object on the table (a real cell frame with its arm at the back otherwise
    gives a twin with an obstacle inside HIRO's chest). Named in a note by its pixel (the
    frame is moved after this); with a calibration it stays an obstacle. Lower envelopes
    stay, the hanging hand merged with a can under it among them: a conservative obstacle
    that the placement then moves clear of the arms.
    """
    ceiling = table.height + MAX_HEIGHT - CEILING

    def robot(f: Fit) -> bool:
        top = f.center[2] + f.size[2] / 2
        return f.made == "envelope" and f.center[0] < table.center[0] and top >= ceiling

    notes = []
    for f in filter(robot, fits):
        u, v = project(f.center, frame, table.world_T_camera)[0]
        notes.append(
            f"no T_world_camera: left out a thing rising past {MAX_HEIGHT * 100:.0f} cm on the "
            f"robot's half of the table, taken as the robot ({f.size[0] * 1000:.0f}x"
            f"{f.size[1] * 1000:.0f} mm at pixel {u:.0f}, {v:.0f})"
        )
    return [f for f in fits if not robot(f)], notes


def _stride(frame: RGBDFrame, cfg: PerceptionConfig) -> int:
    """The configured stride, grown so an HD frame gives no more points than a VGA one."""
    valid = int(np.isfinite(frame.depth).sum())
    stride = cfg.stride
    while stride < 8 and valid / stride**2 > cfg.max_points:
        stride += 1
    return stride


def _keep(
    frame: RGBDFrame,
    stride: int,
    cfg: PerceptionConfig,
    exclude: np.ndarray | None,
    world_T_camera: np.ndarray | None,
) -> np.ndarray:
    """Camera-frame points of ``frame`` inside range and workspace, outside ``exclude``."""
    pts, uv = back_project(frame, stride)
    keep = pts[:, 2] < cfg.max_range
    if exclude is not None:
        if exclude.shape != frame.depth.shape:
            raise FrameError(
                f"{frame.source}: the exclusion mask is {exclude.shape[1]}x{exclude.shape[0]}, "
                f"the frame {frame.depth.shape[1]}x{frame.depth.shape[0]}"
            )
        keep &= ~exclude[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    if cfg.workspace is not None and world_T_camera is not None:
        w = transform(world_T_camera, pts)
        lo, hi = np.asarray(cfg.workspace[:3]), np.asarray(cfg.workspace[3:])
        keep &= within(w, lo, hi)
    return pts[keep]


def perceive_frames(
    frames: list[RGBDFrame],
    cfg: PerceptionConfig | None = None,
    origin: str = "frames",
    world_T_camera: np.ndarray | None = None,
    exclude: np.ndarray | None = None,
) -> Perceived:
    """Segment, fit and describe the scene seen in ``frames`` (one, or a sequence of a scene).

    Args:
        frames: the reference frame first.
        cfg: settings.
        origin: where the frames came from, for messages and the scene's ``source``.
        world_T_camera: the calibrated camera pose in WAIST; overrides the frames' own.
        exclude: (H, W) pixels to drop (the robot's own, from the twin's self-filter).

    Raises:
        perception.PerceptionError: unusable input, no table, or no object.
    """
    # open3d's parallel RANSAC, normals, clustering and ICP sum in a varying order, and on
    # a wide cluttered frame that alone flipped a fit between box and cylinder from run to run:
    # one thread makes the same frame give the same scene (the timing targets are per core).
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        return _perceive(frames, cfg or PerceptionConfig(), origin, world_T_camera, exclude)
    finally:
        o3d.utility.set_max_threads(threads)


def _perceive(
    frames: list[RGBDFrame],
    cfg: PerceptionConfig,
    origin: str,
    world_T_camera: np.ndarray | None,
    exclude: np.ndarray | None,
) -> Perceived:
    t0 = time.perf_counter()
    t_load = t0
    given = frames[0].camera.T_world_camera if world_T_camera is None else world_T_camera
    given = None if given is None else np.asarray(given, dtype=float)
    if cfg.workspace is not None and given is None:
        raise PerceptionError(
            f"{origin}: workspace: a workspace box is in WAIST and needs the camera's pose "
            "(a calibration, or T_world_camera in camera.json); without one the table defines "
            "the frame"
        )
    stride = _stride(frames[0], cfg)
    clouds = [_keep(f, stride, cfg, exclude, given) for f in frames]
    notes: list[str] = [w for w in [_depth_hole(frames[0])] if w]
    motions = [CameraMotion(0, np.eye(4), 0.0, 0.0, False)]
    if len(frames) > 1:
        motions = register_sequence(clouds)
        for m in motions:
            if m.moved:
                notes.append(
                    f"camera moved by {m.translation_mm:.1f} mm / {m.rotation_deg:.2f} "
                    f"deg at frame {m.frame} (compensated before fusing)"
                )
    cloud = fuse(clouds, motions)
    t_cloud = time.perf_counter()
    try:
        table = find_table(cloud, given, cfg.nominal_table_center, cfg.nominal_table_height)
    except NoTableError as err:
        raise NoTableError(f"{origin}: {err}; {_distances(frames[0], cfg.max_range)}") from None
    except PoseMismatchError as err:
        raise PoseMismatchError(f"{origin}: {err}") from None
    if table.derived:
        notes.append(
            "no T_world_camera: the table frame was placed from the table alone (the camera "
            "taken to look across it at the robot), the target at the nominal "
            f"table centre {list(cfg.nominal_table_center)}, its top at height "
            f"{cfg.nominal_table_height}"
        )
    t_table = time.perf_counter()
    world = transform(table.world_T_camera, cloud)
    mask = np.ones(len(world), dtype=bool)
    mask[table.inliers] = False
    fits = separate(
        fit_objects(
            world[mask],
            world[table.inliers],
            table.height,
            table.center,
            table.size,
            table.yaw,
            table.world_T_camera[:3, 3],
            frames[0].camera.fx,
            stride / frames[0].camera.fx,
        )
    )
    if table.derived:
        fits, left = _without_the_robot(fits, table, frames[0])
        notes += left
    t_fit = time.perf_counter()
    if not fits:
        raise NothingOnTable(
            f"{origin}: no object found on the table ({MIN_HEIGHT * 1000:.0f} mm to "
            f"{MAX_HEIGHT * 100:.0f} cm above it); {_distances(frames[0], cfg.max_range)}"
        )
    tops = [f.center + (0.0, 0.0, f.size[2] / 2) for f in fits]
    pixels = [project(p, frames[0], table.world_T_camera)[0] for p in tops]
    colours = [_top_colour(f, frames[0], table.world_T_camera) for f in fits]
    target = choose_target(fits, cfg.target, pixels, colours)
    if table.derived:
        table, fits = _target_at(table, fits, target, cfg.nominal_table_center)
    t = fits[target]
    why = refusal(t.kind, t.size, t.made, cfg.target.max_width)
    if why is not None:
        notes.append(f"the target (object {target}) cannot be grasped: {why}")
    source = f"perception of {origin}" + ("; " + "; ".join(notes) if notes else "")
    scene = scene_from_dict(_scene_dict(fits, target, table, frames[0], source), origin)
    t_end = time.perf_counter()
    timings = {
        "load": t_load - t0,
        "cloud+motion": t_cloud - t_load,
        "table": t_table - t_cloud,
        "objects": t_fit - t_table,
        "roles+scene": t_end - t_fit,
        "total": t_end - t0,
    }
    return Perceived(
        scene,
        frames[0],
        table,
        fits,
        target,
        motions,
        notes,
        {k: v * 1000 for k, v in timings.items()},
    )
