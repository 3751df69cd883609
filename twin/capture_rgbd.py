"""``twin capture --rgbd``: perception, then the capture of the scene it found."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

from PIL import Image

from perception import PerceptionError, Scene
from perception.overlay import draw_overlay
from perception.pipeline import PerceptionConfig, perceive
from perception.rgbd import is_scene_folder
from perception.roles import TargetChoice

from .capture import capture
from .telemetry import NullTelemetry


class RGBDCapture(NamedTuple):
    """What one folder gave."""

    scene: Scene
    notes: list[str]


def scene_folders(path: Path) -> list[Path]:
    """``path`` itself when it is a scene folder, else every scene folder below it, sorted.

    Raises:
        PerceptionError: not a folder, or no scene folder in it.
    """
    if not path.is_dir():
        raise PerceptionError(f"{path}: not a folder")
    if is_scene_folder(path):
        return [path]
    found = sorted(p.parent for p in path.rglob("camera.json"))
    if not found:
        raise PerceptionError(f"{path}: no RGBD scene folder (with a camera.json) inside")
    return found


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
    raise ValueError(f"--target {text!r}: use colour, largest, index:N or pixel:U,V")


def capture_rgbd(
    folder: Path,
    out: Path,
    width: int,
    height: int,
    joint_state: dict[str, float] | None,
    target: TargetChoice,
    telemetry: NullTelemetry | None = None,
) -> RGBDCapture:
    """Perceive ``folder``, capture its twin into ``out`` and add overlay.png, perception.json."""
    p = perceive(folder, PerceptionConfig(target=target))
    tel = telemetry or NullTelemetry()
    tel.rgbd(p.frame.color, p.frame.depth, p.frame.K, p.table.world_T_camera)
    capture(p.scene, out, width, height, joint_state, tel)
    overlay = out / ".overlay.png.tmp"
    Image.fromarray(draw_overlay(p)).save(overlay, format="PNG")
    overlay.replace(out / "overlay.png")
    report = {
        "folder": str(folder),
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
        "timings_ms": p.timings_ms,
    }
    tmp = out / ".perception.json.tmp"
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(out / "perception.json")
    return RGBDCapture(p.scene, p.notes)
