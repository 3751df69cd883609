"""The twin's telemetry: the scene, the robot and the cameras in rerun, or nothing.

One entity tree, what never changes logged once as static:

- ``world/table``, ``world/scene/objects/<id>``: the table and the primitives;
- ``world/rgbd_camera/image/{rgb,depth}``: the RGBD frame with its pinhole (perception);
- ``world/robot/WAIST/.../<body>``: the robot's links in their kinematic tree, each posed
  relative to its parent, so only the six left-arm joints change per tick;
- ``<LARM_JOINT5_Link path>/wrist_cam/image/rgb``: the wrist view (JPEG), pinhole on ``image``;
  ``goal/rgb``.

The servo's own series (v_g, G, t_g, the QP) are logged by ``control.telemetry`` through
:meth:`RerunTelemetry.submit` and :meth:`RerunTelemetry.log_view`; the stream and its processes
belong to ``twin.rerun_sink``. :class:`NullTelemetry` does nothing, so no loop asks whether
rerun is on.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import cv2
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from .rerun_sink import Stream, TelemetryError, stream_session
from .robot import FINGER_JOINTS
from .world import World

__all__ = ["NullTelemetry", "RerunTelemetry", "TelemetryError", "telemetry_session"]

MOVING = tuple(f"LARM_JOINT{i}_Link" for i in range(6))  # re-posed every tick
#: Where the wrist view lives: the camera entity is a child of the hand link.
WRIST_IMAGE = (
    "/world/robot/WAIST/CHEST_JOINT0_Link/LARM_JOINT0_Link/LARM_JOINT1_Link/"
    "LARM_JOINT2_Link/LARM_JOINT3_Link/LARM_JOINT4_Link/LARM_JOINT5_Link/wrist_cam/image"
)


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

    def phase_step(self, i: int, world: World, phase: str) -> None:
        """Log the robot at one streamed step of a pick phase outside the servo."""

    def flush(self) -> None:
        """Wait until everything submitted is logged."""

    def close(self) -> None:
        """Flush and close the sink."""


class RerunTelemetry(NullTelemetry):
    """Logs to a rerun recording stream (file, gRPC server or viewer).

    Per-tick logging runs on a worker thread (:meth:`submit`), mostly while the loop waits for
    the arm to move, so telemetry stays off the control path.

    Args:
        stream: the open stream.
        blueprint: the viewer layout to send; the twin's own when None.
    """

    def __init__(self, stream: Stream, blueprint: Callable[[], object] | None = None) -> None:
        import rerun as rr

        self.rr, self.rec, self.stream = rr, stream.rec, stream
        self.cam_path = WRIST_IMAGE.removesuffix("/image").lstrip("/")
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.send_blueprint((blueprint or twin_blueprint)())
        self._queue: queue.Queue = queue.Queue(maxsize=64)
        self.error: Exception | None = None
        self.worker_ms: list[float] = []  # time the worker spent per submitted call [ms]
        self._worker = threading.Thread(target=self._drain, name="telemetry", daemon=True)
        self._worker.start()

    @property
    def path(self) -> Path | None:
        """The .rrd written, if any (its final name once the run has succeeded)."""
        return self.stream.path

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
            w, x, y, z = m.geom_quat[g]  # MuJoCo's order; rerun takes x, y, z, w
            R = Rotation.from_quat([x, y, z, w]).as_matrix()
            pos, size = m.geom_pos[g], m.geom_size[g]
            colour = (np.clip(m.geom_rgba[g, :3], 0, 1) * 255).astype(np.uint8)
            quat = rr.Quaternion(xyzw=[x, y, z, w])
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
        self.rec.log(path, self.rr.Transform3D(translation=pos, mat3x3=R), static=static)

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

    def submit(self, fn: Callable[..., None], *args) -> None:
        """Run ``fn(*args)`` on the worker thread (arguments the caller no longer changes)."""
        self._queue.put((fn, args))

    def snapshot(self, world: World, image: np.ndarray) -> tuple:
        """What :meth:`log_view` needs of this instant, copied (link poses, the wrist view)."""
        poses = SimpleNamespace(xpos=world.data.xpos.copy(), xmat=world.data.xmat.copy())
        return world.model, poses, image.copy()

    def log_view(self, i: int, view: tuple) -> None:
        """On the worker: the arm's links and the wrist view (JPEG) at tick ``i``."""
        m, d, image = view
        rr, rec = self.rr, self.rec
        rec.set_time("tick", sequence=i)
        for b in self._moving:
            self._relative(m, d, b)
        _, jpeg = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        rec.log(
            f"{self.cam_path}/image/rgb",
            rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"),
        )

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
        """The worker: run queued calls until the sentinel; keep the first failure for close."""
        while (item := self._queue.get()) is not None:
            # after a failure keep consuming, so the loop never blocks on a full queue
            if self.error is None:
                started = time.perf_counter()
                try:
                    item[0](*item[1])
                except Exception as err:  # any failure of rerun's; reported by close()
                    self.error = err
                self.worker_ms.append((time.perf_counter() - started) * 1000)
            self._queue.task_done()

    def flush(self) -> None:
        """Wait until the worker has logged everything submitted so far.

        For a caller that models the servo period's wait, in which the worker logs a tick on
        the robot (the in-process mock advances instantly).
        """
        self._queue.join()

    def close(self) -> None:
        """Log what is queued; the stream itself is closed by its session."""
        self._queue.put(None)
        self._worker.join()
        if self.error is not None:
            raise TelemetryError(f"telemetry stopped logging: {self.error}")


def twin_blueprint(views: tuple = (), plots: tuple = ()):
    """The layout: 3D scene | wrist and goal views (and ``views``) | ``plots``, if any."""
    import rerun.blueprint as rrb

    columns = [
        rrb.Spatial3DView(name="twin", origin="/world"),
        rrb.Vertical(
            rrb.Spatial2DView(name="wrist camera", origin=WRIST_IMAGE),
            rrb.Spatial2DView(name="goal", origin="/goal"),
            *views,
        ),
    ]
    if plots:
        columns.append(rrb.Vertical(*plots))
    shares = [3, 2, 2][: len(columns)]
    return rrb.Blueprint(rrb.Horizontal(*columns, column_shares=shares), collapse_panels=True)


@contextmanager
def telemetry_session(
    mode: str, run_dir: Path, app: str, blueprint: Callable[[], object] | None = None
) -> Iterator[NullTelemetry]:
    """The telemetry of one run on the stream ``--rerun`` names (``twin.rerun_sink``).

    The worker is drained before the stream closes, and a saved .rrd reaches its place only
    if the run succeeds.
    """
    with stream_session(mode, run_dir, app) as stream:
        tel = NullTelemetry() if stream is None else RerunTelemetry(stream, blueprint)
        try:
            yield tel
        finally:
            tel.close()
