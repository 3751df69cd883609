"""Telemetry: every stage shown live in rerun, or nothing, chosen once at start-up.

One entity tree, what never changes logged once as static:

- ``world/table``, ``world/scene/objects/<id>``: the table and the primitives;
- ``world/rgbd_camera/image/{rgb,depth}``: the RGBD frame with its pinhole (perception);
- ``world/robot/WAIST/.../<body>``: the robot's links in their kinematic tree, each posed
  relative to its parent, so only the six left-arm joints change per tick;
- ``<LARM_JOINT5_Link path>/wrist_cam/image/rgb``: the wrist view (JPEG), pinhole on ``image``;
  ``goal/rgb``;
- ``<wrist_cam>/avoid``: the 180 safety values as coloured points on a sphere around the
  camera (green safe, red blocked), with ``v_g`` (blue) and ``g_max`` (yellow) as arrows;
- ``control/joints`` (measured and commanded), ``control/error`` (Δx, Δy, Δz [mm], Δφ, Δθ,
  Δψ [deg]), ``control/status`` (t_g, QP ok, per-stage ms): time series on the ``tick``
  timeline.

:class:`NullTelemetry` does nothing, so the servo loop never asks whether rerun is on. rerun is
imported only when a real sink is chosen.
"""

from __future__ import annotations

import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import cv2
import mujoco
import numpy as np

from .robot import ARM_JOINTS, FINGER_JOINTS
from .world import World

MOVING = tuple(f"LARM_JOINT{i}_Link" for i in range(6))  # re-posed every tick
#: Where the wrist view lives: the camera entity is a child of the hand link.
WRIST_IMAGE = (
    "/world/robot/WAIST/CHEST_JOINT0_Link/LARM_JOINT0_Link/LARM_JOINT1_Link/"
    "LARM_JOINT2_Link/LARM_JOINT3_Link/LARM_JOINT4_Link/LARM_JOINT5_Link/wrist_cam/image"
)
AVOID_RADIUS = 0.06  # [m]: sphere the safety map is drawn on
ARROW_COLOURS = np.array([[0, 120, 255], [255, 200, 0]], np.uint8)  # v_g blue, g_max yellow
SERIES = {
    "control/joints": [f"q {n}" for n in ARM_JOINTS] + [f"cmd {n}" for n in ARM_JOINTS],
    "control/error": ["dx mm", "dy mm", "dz mm", "dphi deg", "dtheta deg", "dpsi deg"],
    "control/status": ["t_g", "qp ok", "render ms", "policy ms", "qp ms", "io ms"],
}


class TelemetryError(RuntimeError):
    """A telemetry sink cannot be opened (no display for spawn, rerun CLI missing)."""


class NullTelemetry:
    """The do-nothing sink: same methods, no cost."""

    path: Path | None = None

    def scene(self, world: World) -> None:
        """Log the table, objects and robot geometry (static)."""

    def rgbd(
        self, color: np.ndarray, depth: np.ndarray, K: np.ndarray, world_T_camera: np.ndarray
    ) -> None:
        """Log the perception frame with its pinhole (static)."""

    def goal(self, image: np.ndarray) -> None:
        """Log the goal image (static)."""

    def wrist_pinhole(self, k) -> None:
        """Log the wrist camera's pinhole (static)."""

    def current(self, image: np.ndarray) -> None:
        """Log the wrist view of a still robot (static)."""

    def tick(
        self,
        i: int,
        world: World,
        image: np.ndarray,
        tick,
        v_g: np.ndarray,
        safety: np.ndarray,
        g_max: np.ndarray | None,
    ) -> None:
        """Log one servo iteration."""

    def phase_step(self, i: int, world: World, phase: str) -> None:
        """Log the robot at one streamed step of a pick phase outside the servo."""

    def close(self) -> None:
        """Flush and close the sink."""


def _quat_xyzw(R: np.ndarray) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).flatten())
    return [q[1], q[2], q[3], q[0]]


class RerunTelemetry(NullTelemetry):
    """Logs to a rerun recording stream (file, gRPC server or viewer).

    Args:
        rec: the recording stream, its sinks already set.
        path: the .rrd written, if any.
    """

    def __init__(self, rec, path: Path | None = None) -> None:
        import rerun as rr

        self.rr, self.rec, self.path = rr, rec, path
        self.cam_path = WRIST_IMAGE.removesuffix("/image").lstrip("/")
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for path_, names in SERIES.items():
            rec.log(path_, rr.SeriesLines(names=names), static=True)
        from .sphere import sphere_points

        self._points = np.asarray(sphere_points())
        rec.send_blueprint(blueprint())
        self._queue: queue.Queue = queue.Queue(maxsize=64)
        self.error: Exception | None = None
        self.worker_ms: list[float] = []  # time the worker spent per tick [ms]
        self._worker = threading.Thread(target=self._drain, name="telemetry", daemon=True)
        self._worker.start()

    def _paths(self, m: mujoco.MjModel) -> dict[int, str]:
        paths = {}
        for b in range(1, m.nbody):
            parent = m.body_parentid[b]
            base = paths.get(
                parent, "world/robot" if m.body_rootid[b] == self._root else "world/scene/objects"
            )
            paths[b] = f"{base}/{m.body(b).name}"
        return paths

    def scene(self, world: World) -> None:
        """Table, primitives and every robot link's visual geometry, static."""
        rr, m, d = self.rr, world.model, world.data
        self._root = m.body("WAIST").id
        self.paths = self._paths(m)
        self.paths[m.body("table").id] = "world/table"
        for g in range(m.ngeom):
            body = m.geom_bodyid[g]
            robot = m.body_rootid[body] == self._root
            if body == 0 or (robot and m.geom_group[g] != 2) or m.geom_rgba[g, 3] == 0:
                continue  # the floor; robot collision geometry (the visual twin is enough)
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, m.geom_quat[g])
            R, pos, size = R.reshape(3, 3), m.geom_pos[g], m.geom_size[g]
            colour = (np.clip(m.geom_rgba[g, :3], 0, 1) * 255).astype(np.uint8)
            quat = rr.Quaternion(xyzw=_quat_xyzw(R))
            t = m.geom_type[g]
            if t == mujoco.mjtGeom.mjGEOM_BOX:
                arch = rr.Boxes3D(
                    centers=[pos],
                    half_sizes=[size],
                    quaternions=[quat],
                    colors=[colour],
                    fill_mode="solid",
                )
            elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
                arch = rr.Capsules3D(
                    lengths=[2 * size[1]],
                    radii=[size[0]],
                    translations=[pos - R[:, 2] * size[1]],
                    quaternions=[quat],
                    colors=[colour],
                )
            elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
                arch = rr.Cylinders3D(
                    lengths=[2 * size[1]],
                    radii=[size[0]],
                    centers=[pos],
                    quaternions=[quat],
                    colors=[colour],
                    fill_mode="solid",
                )
            else:
                continue
            leaf = (m.geom(g).name or f"geom{g}").split("/")[-1]  # "target/cross_x" -> "cross_x"
            self.rec.log(f"{self.paths[body]}/{leaf}", arch, static=True)
        for b in range(1, m.nbody):
            if m.body(b).name not in MOVING:
                self._relative(m, d, b, static=True)
        self.cam_path = f"{self.paths[m.body('LARM_JOINT5_Link').id]}/wrist_cam"
        self._moving = [m.body(name).id for name in MOVING]
        self._fingers = [m.body(f"{name}_Link").id for name in FINGER_JOINTS]
        # the safety map lives in the camera frame: its points are static, only colours change
        self.rec.log(
            f"{self.cam_path}/avoid/points",
            rr.Points3D(AVOID_RADIUS * self._points, radii=0.002),
            static=True,
        )
        self.rec.log(
            f"{self.cam_path}/avoid/arrows",
            rr.Arrows3D(
                origins=np.zeros((2, 3)),
                vectors=np.zeros((2, 3)),
                colors=ARROW_COLOURS,
                labels=["v_g", "g_max"],
            ),
            static=False,
        )
        c = world.camera_id
        q = m.cam_quat[c]
        self.rec.log(
            self.cam_path,
            rr.Transform3D(translation=m.cam_pos[c], quaternion=rr.Quaternion(xyzw=[*q[1:], q[0]])),
            static=True,
        )

    def _relative(self, m: mujoco.MjModel, d, b: int, static: bool = False) -> None:
        """Log body ``b``'s pose relative to its parent."""
        p = m.body_parentid[b]
        Rp = d.xmat[p].reshape(3, 3)
        R = Rp.T @ d.xmat[b].reshape(3, 3)
        t = Rp.T @ (d.xpos[b] - d.xpos[p])
        self.rec.log(self.paths[b], self.rr.Transform3D(translation=t, mat3x3=R), static=static)

    def _pose(self, path: str, pos: np.ndarray, R: np.ndarray, static: bool = False) -> None:
        rr = self.rr
        self.rec.log(
            path,
            rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=_quat_xyzw(R))),
            static=static,
        )

    def rgbd(
        self, color: np.ndarray, depth: np.ndarray, K: np.ndarray, world_T_camera: np.ndarray
    ) -> None:
        """The perception frame where the camera stood (OpenCV axes), static."""
        rr = self.rr
        self._pose("world/rgbd_camera", world_T_camera[:3, 3], world_T_camera[:3, :3], static=True)
        h, w = depth.shape
        self.rec.log(
            "world/rgbd_camera/image",
            rr.Pinhole(
                image_from_camera=K,
                width=w,
                height=h,
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.1,
            ),
            static=True,
        )
        self.rec.log(
            "world/rgbd_camera/image/rgb", rr.Image(color).compress(jpeg_quality=85), static=True
        )
        mm = np.where(np.isfinite(depth), depth * 1000, 0).astype(np.uint16)
        self.rec.log("world/rgbd_camera/image/depth", rr.DepthImage(mm, meter=1000.0), static=True)

    def wrist_pinhole(self, k) -> None:
        """The wrist camera's pinhole (MuJoCo axes: right, up, back), static."""
        rr = self.rr
        self.rec.log(
            f"{self.cam_path}/image",
            rr.Pinhole(
                focal_length=[k.fx, k.fy],
                principal_point=[k.cx, k.cy],
                width=k.width,
                height=k.height,
                camera_xyz=rr.ViewCoordinates.RUB,
                image_plane_distance=0.05,
            ),
            static=True,
        )

    def current(self, image: np.ndarray) -> None:
        """The wrist view of a still robot, static."""
        self.rec.log(f"{self.cam_path}/image/rgb", self.rr.Image(image), static=True)

    def goal(self, image: np.ndarray) -> None:
        """The goal view, static."""
        self.rec.log("goal/rgb", self.rr.Image(image), static=True)

    def tick(
        self,
        i: int,
        world: World,
        image: np.ndarray,
        tick,
        v_g: np.ndarray,
        safety: np.ndarray,
        g_max: np.ndarray | None,
    ) -> None:
        """Queue one iteration's links, wrist view, safety map and time series.

        The loop only copies what it must (link poses, arrays); a worker thread encodes and
        logs it, mostly while the loop waits for the arm to move (``period``), so telemetry
        stays off the control path.
        """
        poses = SimpleNamespace(xpos=world.data.xpos.copy(), xmat=world.data.xmat.copy())
        snapshot = (i, world.model, poses, image.copy(), tick, np.array(v_g), np.array(safety))
        self._queue.put((*snapshot, None if g_max is None else np.array(g_max)))

    def phase_step(self, i: int, world: World, phase: str) -> None:
        """Log the arm and fingers at step ``i`` of the pick on the ``pick_step`` timeline.

        Logged from the caller's thread: the pick's phases wait a servo period per step.
        """
        rr, rec = self.rr, self.rec
        rec.set_time("pick_step", sequence=i)
        for b in (*self._moving, *self._fingers):
            self._relative(world.model, world.data, b)
        rec.log("control/phase", rr.TextLog(phase))

    def _drain(self) -> None:
        """The worker: log queued ticks until the sentinel; keep the first failure for close."""
        while (item := self._queue.get()) is not None:
            if self.error is not None:
                continue  # keep consuming, so the loop never blocks on a full queue
            started = time.perf_counter()
            try:
                self._log_tick(*item)
            except Exception as err:  # any failure of rerun's; reported by close()
                self.error = err
            self.worker_ms.append((time.perf_counter() - started) * 1000)

    def _log_tick(
        self,
        i: int,
        m: mujoco.MjModel,
        d: SimpleNamespace,
        image: np.ndarray,
        tick,
        v_g: np.ndarray,
        safety: np.ndarray,
        g_max: np.ndarray | None,
    ) -> None:
        """Log one iteration (12 calls) from the worker thread."""
        rr, rec = self.rr, self.rec
        rec.set_time("tick", sequence=i)
        for b in self._moving:
            self._relative(m, d, b)
        _, jpeg = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        rec.log(
            f"{self.cam_path}/image/rgb",
            rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"),
        )
        g = np.clip(safety, 0.0, 1.0)
        colours = np.empty((len(g), 3), np.uint8)
        colours[:, 0], colours[:, 1], colours[:, 2] = 255 * g, 255 * (1 - g), 0
        rec.log(f"{self.cam_path}/avoid/points", rr.Points3D.from_fields(colors=colours))
        arrows = np.array([_unit(v_g[:3]), g_max if g_max is not None else np.zeros(3)])
        rec.log(
            f"{self.cam_path}/avoid/arrows",
            rr.Arrows3D.from_fields(vectors=1.5 * AVOID_RADIUS * arrows),
        )
        rec.log("control/joints", rr.Scalars(np.concatenate([tick.q, tick.command])))
        rec.log("control/error", rr.Scalars(np.concatenate([tick.error_mm, tick.error_deg])))
        rec.log(
            "control/status",
            rr.Scalars(
                [
                    tick.threshold,
                    1.0 if tick.qp == "solved" else 0.0,
                    tick.render_ms,
                    tick.policy_ms,
                    tick.qp_ms,
                    tick.io_ms,
                ]
            ),
        )

    server: subprocess.Popen | None = None  # the gRPC server of --rerun serve

    def close(self) -> None:
        """Log what is queued, flush everything to the sinks (and stop a server we started)."""
        self._queue.put(None)
        self._worker.join()
        self.rec.flush()
        self.rec.disconnect()
        if self.server is not None:
            os.killpg(self.server.pid, signal.SIGTERM)
            self.server.wait(5)
        if self.error is not None:
            raise TelemetryError(f"telemetry stopped logging: {self.error}")


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def blueprint():
    """The default layout: 3D scene | wrist and goal views | avoid map | plots."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="twin", origin="/world"),
            rrb.Vertical(
                rrb.Spatial2DView(name="wrist camera", origin=WRIST_IMAGE),
                rrb.Spatial2DView(name="goal", origin="/goal"),
                rrb.Spatial3DView(
                    name="avoid map", origin=WRIST_IMAGE.removesuffix("/image") + "/avoid"
                ),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="pose error (mm, deg)", origin="/control/error"),
                rrb.TimeSeriesView(
                    name="joints: measured and commanded [rad]", origin="/control/joints"
                ),
                rrb.TimeSeriesView(name="t_g, QP status, timings [ms]", origin="/control/status"),
            ),
            column_shares=[3, 2, 2],
        ),
        collapse_panels=True,
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def open_telemetry(mode: str, run_dir: Path, app: str) -> NullTelemetry:
    """The sink ``--rerun`` names.

    ``off``; ``save`` (``run_dir/<app>.rrd``) or a ``.rrd`` path; ``serve`` (a loopback-only
    gRPC server a viewer connects to); ``spawn`` (a viewer, where there is a display).

    Raises:
        TelemetryError: spawn without a display, or the rerun CLI missing for serve.
        ValueError: an unknown mode.
    """
    if mode == "off":
        return NullTelemetry()
    import rerun as rr

    rec = rr.RecordingStream(f"twinservo_{app}", recording_id=f"{app}-{time.time_ns()}")
    if mode == "save" or mode.endswith(".rrd"):
        path = run_dir / f"{app}.rrd" if mode == "save" else Path(mode)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
        return RerunTelemetry(rec, path)
    if mode == "spawn":
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise TelemetryError(
                "--rerun spawn needs a display (none here): use --rerun save "
                "or --rerun serve and open the viewer elsewhere"
            )
        rec.spawn()
        return RerunTelemetry(rec)
    if mode == "serve":
        exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
        if not Path(exe).exists():
            raise TelemetryError("--rerun serve needs the rerun CLI (pip's rerun-sdk provides it)")
        port = _free_port()
        server = subprocess.Popen(
            [exe, "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own process group: the CLI wrapper has a child
        )
        time.sleep(1.0)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        rec.connect_grpc(url)
        print(
            f"rerun: serving on {url} (loopback only, while the run lasts); "
            f"view with: rerun --connect {url}"
        )
        tel = RerunTelemetry(rec)
        tel.server = server
        return tel
    raise ValueError(f"--rerun {mode!r}: use spawn, serve, save, FILE.rrd or off")


@contextmanager
def telemetry_session(mode: str, run_dir: Path, app: str) -> Iterator[NullTelemetry]:
    """A sink for one run; a saved .rrd reaches its final place only if the run succeeds.

    With ``save`` (``run_dir/<app>.rrd``) or a ``.rrd`` path, the recording is written beside
    the run folder under a temporary name and renamed in at the end, so a failed run leaves no
    half-written file and no run folder behind.
    """
    final = (
        run_dir / f"{app}.rrd"
        if mode == "save"
        else (Path(mode) if mode.endswith(".rrd") else None)
    )
    if final is None:
        tel = open_telemetry(mode, run_dir, app)
        try:
            yield tel
        finally:
            tel.close()
        return
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    partial = run_dir.parent / f".{run_dir.name}.{app}.{os.getpid()}.partial.rrd"
    tel = open_telemetry(str(partial), run_dir, app)
    try:
        yield tel
        tel.close()
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(partial, final)
        tel.path = final
    finally:
        partial.unlink(missing_ok=True)
