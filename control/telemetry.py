"""The servo's telemetry: its time series and the avoid map, beside the twin's views.

- ``<wrist_cam>/avoid``: the 180 safety values as coloured points on a sphere around the
  camera (green safe, red blocked; grey on a step that needed none), with ``v_g`` (blue) and
  ``g_max`` (yellow) as arrows;
- ``control/joints`` (measured and commanded), ``control/error`` (Δx, Δy, Δz [mm], Δφ, Δθ,
  Δψ [deg]), ``control/status`` (t_g, QP ok, per-stage ms): time series on the ``tick``
  timeline.

The twin's sink (``twin.telemetry``) logs the scene, the robot and the wrist view; this module
adds what only the loop knows, from a typed :class:`~control.tick.Tick`.
"""

from __future__ import annotations

import numpy as np

from twin.robot import ARM_JOINTS
from twin.sphere import sphere_points
from twin.telemetry import WRIST_IMAGE, NullTelemetry, RerunTelemetry, twin_blueprint
from twin.world import World

from .tick import Tick

AVOID_RADIUS = 0.06  # [m]: sphere the safety map is drawn on
ARROW_COLOURS = np.array([[0, 120, 255], [255, 200, 0]], np.uint8)  # v_g blue, g_max yellow
SERIES = {
    "control/joints": [f"q {n}" for n in ARM_JOINTS] + [f"cmd {n}" for n in ARM_JOINTS],
    "control/error": ["dx mm", "dy mm", "dz mm", "dphi deg", "dtheta deg", "dpsi deg"],
    "control/status": ["t_g", "qp ok", "render ms", "policy ms", "qp ms", "io ms"],
}


def servo_blueprint():
    """The servo's layout: 3D scene | wrist and goal views, avoid map | plots."""
    import rerun.blueprint as rrb

    avoid = rrb.Spatial3DView(
        name="avoid map", origin=WRIST_IMAGE.removesuffix("/image") + "/avoid"
    )
    plots = (
        rrb.TimeSeriesView(name="pose error (mm, deg)", origin="/control/error"),
        rrb.TimeSeriesView(name="joints: measured and commanded [rad]", origin="/control/joints"),
        rrb.TimeSeriesView(name="t_g, QP status, timings [ms]", origin="/control/status"),
    )
    return twin_blueprint((avoid,), plots)


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


class ServoTelemetry:
    """What a servo loop logs, on the twin's sink (a :class:`NullTelemetry` logs nothing).

    Args:
        twin: the run's sink; ``None`` for none.
    """

    def __init__(self, twin: NullTelemetry | None = None) -> None:
        self.twin = twin or NullTelemetry()
        self._rerun = self.twin if isinstance(self.twin, RerunTelemetry) else None

    def start(self, world: World, goal_image: np.ndarray, intrinsics) -> None:
        """The static part: scene, goal view, wrist pinhole, series names, avoid sphere."""
        self.twin.scene(world)
        self.twin.goal(goal_image)
        self.twin.wrist_pinhole(intrinsics)
        if (tel := self._rerun) is None:
            return
        rr, rec = tel.rr, tel.rec
        for path, names in SERIES.items():
            rec.log(path, rr.SeriesLines(names=names), static=True)
        rec.log(
            f"{tel.cam_path}/avoid/points",
            rr.Points3D(AVOID_RADIUS * np.asarray(sphere_points()), radii=0.002),
            static=True,
        )
        rec.log(
            f"{tel.cam_path}/avoid/arrows",
            rr.Arrows3D(
                origins=np.zeros((2, 3)),
                vectors=np.zeros((2, 3)),
                colors=ARROW_COLOURS,
                labels=["v_g", "g_max"],
            ),
        )

    def tick(
        self,
        i: int,
        world: World,
        image: np.ndarray,
        tick: Tick,
        v_g: np.ndarray,
        safety: np.ndarray | None,
        g_max: np.ndarray | None,
    ) -> None:
        """Queue iteration ``i``: the loop copies what it must, the sink's worker logs it.

        ``safety`` is None on a step whose G was not needed (no obstacle within reach).
        """
        if (tel := self._rerun) is None:
            return
        g = None if g_max is None else np.array(g_max)
        G = None if safety is None else safety.copy()
        tel.submit(self._log, i, tel.snapshot(world, image), tick, np.array(v_g), G, g)

    def phase_step(self, i: int, world: World, phase: str) -> None:
        """The robot at one streamed step of a pick phase outside the servo."""
        self.twin.phase_step(i, world, phase)

    def _log(
        self,
        i: int,
        view: tuple,
        tick: Tick,
        v_g: np.ndarray,
        safety: np.ndarray | None,
        g_max: np.ndarray | None,
    ) -> None:
        """On the worker: the twin's view, then the avoid map and the three series.

        A step that needed no G shows the sphere grey.
        """
        tel = self._rerun
        assert tel is not None
        rr, rec = tel.rr, tel.rec
        tel.log_view(i, view)
        colours = np.full((len(sphere_points()), 3), 128, np.uint8)
        if safety is not None:
            g = np.clip(safety, 0.0, 1.0)
            colours[:, 0], colours[:, 1], colours[:, 2] = 255 * g, 255 * (1 - g), 0
        rec.log(f"{tel.cam_path}/avoid/points", rr.Points3D.from_fields(colors=colours))
        arrows = np.array([_unit(v_g[:3]), g_max if g_max is not None else np.zeros(3)])
        rec.log(
            f"{tel.cam_path}/avoid/arrows",
            rr.Arrows3D.from_fields(vectors=1.5 * AVOID_RADIUS * arrows),
        )
        rec.log("control/joints", rr.Scalars(np.concatenate([tick.q, tick.command])))
        rec.log("control/error", rr.Scalars(np.concatenate([tick.error_mm, tick.error_deg])))
        ok = 1.0 if tick.qp == "solved" else 0.0
        rec.log(
            "control/status",
            rr.Scalars(
                [tick.threshold, ok, tick.render_ms, tick.policy_ms, tick.qp_ms, tick.io_ms]
            ),
        )
