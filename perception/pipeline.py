"""From an RGBD scene folder to the scene description the twin spawns."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .cloud import back_project, transform
from .motion import CameraMotion, fuse, register_sequence
from .objects import Fit, fit_objects, separate
from .rgbd import RGBDFrame, load_folder
from .roles import TargetChoice, choose_target
from .scene import Scene, scene_from_dict
from .table import TablePlane, find_table


class PerceptionConfig(BaseModel):
    """Settings of the perception pipeline."""

    model_config = ConfigDict(extra="forbid")

    nominal_table_center: tuple[float, float] = Field(
        (0.40, 0.10), description="table centre x, y in WAIST when the camera pose is unknown [m]"
    )
    nominal_table_height: float = Field(-0.12, description="its top's z in WAIST [m]")
    max_range: float = Field(1.6, gt=0, description="depth beyond this is ignored [m]")
    stride: int = Field(2, ge=1, le=4, description="use every n-th pixel row and column")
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
    c, s = np.cos(f.yaw), np.sin(f.yaw)
    xy = np.column_stack([gx.ravel(), gy.ravel()]) @ np.array([[c, s], [-s, c]])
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
            "quaternion": [math.cos(f.yaw / 2), 0.0, 0.0, math.sin(f.yaw / 2)],
            "confidence": round(f.confidence, 4),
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
    cfg = cfg or PerceptionConfig()
    t0 = time.perf_counter()
    frames = load_folder(folder)
    t_load = time.perf_counter()
    clouds = []
    for f in frames:
        pts, _ = back_project(f, cfg.stride)
        clouds.append(pts[pts[:, 2] < cfg.max_range])
    notes: list[str] = []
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
    given = frames[0].camera.T_world_camera
    table = find_table(
        cloud,
        None if given is None else np.asarray(given),
        cfg.nominal_table_center,
        cfg.nominal_table_height,
    )
    if table.derived:
        notes.append(
            "no T_world_camera: the table frame was placed at the nominal table pose "
            f"(centre {list(cfg.nominal_table_center)}, height "
            f"{cfg.nominal_table_height})"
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
        )
    )
    t_fit = time.perf_counter()
    tops = [f.center + (0.0, 0.0, f.size[2] / 2) for f in fits]
    pixels = [project(p, frames[0], table.world_T_camera)[0] for p in tops]
    colours = [_top_colour(f, frames[0], table.world_T_camera) for f in fits]
    target = choose_target(fits, cfg.target, pixels, colours)
    source = f"perception of {folder}" + ("; " + "; ".join(notes) if notes else "")
    scene = scene_from_dict(_scene_dict(fits, target, table, frames[0], source), str(folder))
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
