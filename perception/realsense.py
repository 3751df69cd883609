"""RGB-D frames from the RealSense SDK: a live camera or a recording, through one code path.

A live camera and a recording are both opened as an SDK pipeline; from there the frames take
the same way: depth mapped into the colour image (``rs.align``, skipped when the two streams
are already registered, where it would only punch occlusion holes), the SDK's spatial and
temporal filters in the disparity domain, intrinsics, distortion and depth scale read from the
stream profiles, never typed in. A live capture then fuses its last frames into one (the
per-pixel median of the valid readings), which halves the depth noise a single frame carries.

Recordings in this SDK are ROS 2 bags (``.db3``); older SDKs wrote ROS 1 ``.bag`` files, which
play back the same way. :func:`record_frames` writes any frames (a fixture folder, say) into a
``.db3`` through the SDK's software device, so the live code path runs without a camera.
"""

from __future__ import annotations

import gc
import multiprocessing
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyrealsense2 as rs

from .files import replacing
from .rgbd import CameraJson, FrameError, RGBDFrame, validate_frame


class NoCameraError(FrameError):
    """No RealSense is connected (or not the one asked for)."""


RECORDING_SUFFIXES = (".db3", ".bag")
MAX_RECORDING_FRAMES = 10_000  # a longer recording is read up to here
PLAYBACK_ATTEMPTS = 3


def camera_serials() -> list[str]:
    """Serial numbers of the RealSense cameras connected now."""
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


def _registered(depth: rs.video_stream_profile, color: rs.video_stream_profile) -> bool:
    """Whether depth already lies in the colour image (same pinhole, identity extrinsics)."""
    a, b = depth.get_intrinsics(), color.get_intrinsics()
    same = (a.width, a.height) == (b.width, b.height) and np.allclose(
        [a.fx, a.fy, a.ppx, a.ppy, *a.coeffs], [b.fx, b.fy, b.ppx, b.ppy, *b.coeffs], atol=1e-3
    )
    try:
        e = depth.get_extrinsics_to(color)
    except RuntimeError:  # none recorded: only a registered pair can be used as it is
        return same
    return same and np.allclose(e.rotation, np.eye(3).ravel()) and np.allclose(e.translation, 0)


class _Filters:
    """The SDK's spatial and temporal filters, run in the disparity domain as the SDK advises."""

    def __init__(self) -> None:
        self._steps = [
            rs.disparity_transform(True),
            rs.spatial_filter(),
            rs.temporal_filter(),
            rs.disparity_transform(False),
        ]

    def __call__(self, depth: rs.frame) -> rs.frame:
        for step in self._steps:
            depth = step.process(depth)
        return depth


def _camera(profile: rs.video_stream_profile, depth_scale: float) -> CameraJson:
    k = profile.get_intrinsics()
    coeffs = [float(c) for c in k.coeffs]
    return CameraJson(
        width=k.width,
        height=k.height,
        fx=k.fx,
        fy=k.fy,
        cx=k.ppx,
        cy=k.ppy,
        depth_scale=float(f"{1.0 / depth_scale:.7g}"),  # the SDK's float32 0.001: 1000
        distortion=coeffs if any(coeffs) else None,
    )


class _Convert:
    """SDK framesets of one pipeline to checked RGB-D frames: the path every source shares."""

    def __init__(self, profile: rs.pipeline_profile, origin: str, filtered: bool) -> None:
        """Raises FrameError when the source lacks a depth or a colour stream."""
        for stream in (rs.stream.depth, rs.stream.color):
            if not any(p.stream_type() == stream for p in profile.get_streams()):
                raise FrameError(f"{origin}: has no {stream.name} stream (depth and colour needed)")
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
        d_prof = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        c_prof = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self._align = None if _registered(d_prof, c_prof) else rs.align(rs.stream.color)
        self._filters = _Filters() if filtered else None
        self._camera = _camera(c_prof, scale)
        self._origin = origin
        self._half_period_ms = 500.0 / max(c_prof.fps(), 1)

    def __call__(self, fs: rs.composite_frame, index: int) -> tuple[int, RGBDFrame] | None:
        """(the depth frame's number, the frame), or None for an unusable frameset.

        Unusable: a stream is missing, or the two images lie more than half a frame apart.
        """
        if self._align is not None:
            fs = self._align.process(fs)
        depth, color = fs.get_depth_frame(), fs.get_color_frame()
        if not depth or not color:
            return None
        if abs(depth.get_timestamp() - color.get_timestamp()) > self._half_period_ms:
            return None  # paired with a neighbour's image: the next frameset matches
        number = depth.get_frame_number()
        if self._filters is not None:
            depth = self._filters(depth)
        rgb = np.asanyarray(color.get_data())
        if color.profile.format() == rs.format.bgr8:
            rgb = rgb[..., ::-1]
        raw = np.asanyarray(depth.get_data()).copy()
        name, stamp = f"{self._origin}#{index}", fs.get_timestamp() / 1000  # the SDK's ms
        return number, validate_frame(np.ascontiguousarray(rgb), raw, self._camera, name, stamp)


def fuse_static(frames: Sequence[RGBDFrame]) -> RGBDFrame:
    """One frame from several of a still camera: per-pixel median of the valid depths.

    A pixel keeps a reading where at least half the frames have one (a reading that comes and
    goes is an edge or a dark spot, where a single frame's value is least trustworthy).
    """
    if len(frames) == 1:
        return frames[0]
    stack = np.stack([f.depth for f in frames])
    valid = np.isfinite(stack).sum(axis=0)
    depth = np.full(stack.shape[1:], np.nan, dtype=np.float32)
    keep = valid * 2 >= len(frames)
    with np.errstate(all="ignore"):
        depth[keep] = np.nanmedian(stack[:, keep], axis=0)
    last = frames[-1]
    return last._replace(depth=depth)


@contextmanager
def _started(config: rs.config, origin: str) -> Iterator[tuple[rs.pipeline, rs.pipeline_profile]]:
    pipeline = rs.pipeline()
    try:
        profile = pipeline.start(config)
    except RuntimeError as err:
        raise FrameError(f"{origin}: cannot start: {err}") from None
    try:
        yield pipeline, profile
    finally:
        pipeline.stop()


def _serial(profile: rs.pipeline_profile) -> str | None:
    device = profile.get_device()
    if device.supports(rs.camera_info.serial_number):
        return device.get_info(rs.camera_info.serial_number)
    return None


def _play(path: Path, filtered: bool) -> tuple[dict[int, RGBDFrame], str | None]:
    """Every frame of a recording by its depth frame number, and the camera's serial."""
    config = rs.config()
    try:
        # Played in a loop, and read until it wraps: at the end of a file the SDK stops the
        # pipeline and may drop what it still holds, so the end is never waited for.
        config.enable_device_from_file(str(path), repeat_playback=True)
    except RuntimeError as err:
        raise FrameError(f"{path}: not a RealSense recording ({err})") from None
    got: dict[int, RGBDFrame] = {}
    with _started(config, str(path)) as (pipeline, profile):
        profile.get_device().as_playback().set_real_time(False)
        convert = _Convert(profile, str(path), filtered)
        last, passes, added = -1, 0, 0
        for _ in range(MAX_RECORDING_FRAMES):
            try:
                fs = pipeline.wait_for_frames(5000)
            except RuntimeError:
                break
            item = convert(fs, len(got))
            if item is None:
                continue
            number, frame = item
            if number <= last:  # wrapped: one pass over the file ended
                if passes and not added:
                    break  # a whole pass brought nothing new: every frame has been read
                passes, added = passes + 1, 0
            last = number
            if number not in got:
                got[number], added = frame, added + 1
        serial = _serial(profile)
    return got, serial


def read_recording(
    path: Path, filtered: bool = False, limit: int | None = None
) -> tuple[list[RGBDFrame], str | None]:
    """Every frame of a RealSense recording, in order, and the recording camera's serial.

    Recordings are ``.db3`` from this SDK, or ``.bag`` from older ones.

    Raises:
        FrameError: missing, unreadable, or without depth and colour; the message names it.
    """
    if not path.is_file():
        raise FrameError(f"{path}: missing")
    if path.suffix not in RECORDING_SUFFIXES:
        raise FrameError(f"{path}: a recording ends in {' or '.join(RECORDING_SUFFIXES)}")
    # A playback that starts and delivers nothing is retried (seen here under load, on
    # recordings of a single frame). The SDK's playback has also crashed its process under
    # load: it runs in a child process, so a crash is one failed attempt, not the caller's end.
    got, serial, crashed = {}, None, 0
    for _ in range(PLAYBACK_ATTEMPTS):
        try:
            with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
                got, serial = pool.submit(_play, path, filtered).result()
        except BrokenProcessPool:
            crashed += 1
            continue
        if got:
            break
    if not got and crashed:
        raise FrameError(f"{path}: the RealSense SDK crashed reading it ({crashed} attempts)")
    if not got:
        raise FrameError(f"{path}: holds no frame with both depth and colour")
    frames = [got[n] for n in sorted(got)]
    frames = [f._replace(source=f"{path}#{i}") for i, f in enumerate(frames)]
    return (frames[:limit] if limit else frames), serial


def _live_config(serial: str | None, width: int, height: int, fps: int) -> rs.config:
    serials = camera_serials()
    if not serials:
        raise NoCameraError("no RealSense camera connected")
    if serial is not None and serial not in serials:
        raise NoCameraError(f"no RealSense with serial {serial} (connected: {', '.join(serials)})")
    config = rs.config()
    if serial is not None:
        config.enable_device(serial)
    config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    return config


def read_live(
    serial: str | None = None,
    frames: int = 10,
    warmup: int = 30,
    width: int = 1280,
    height: int = 720,
    fps: int = 30,
) -> tuple[RGBDFrame, str | None]:
    """One fused frame from a live RealSense and its serial, after ``warmup`` frames.

    The warm-up frames let auto-exposure settle.

    Raises:
        NoCameraError: none is connected, or not the one with ``serial``.
        FrameError: it started but delivered no usable frame.
    """
    config = _live_config(serial, width, height, fps)
    origin = f"realsense:{serial or 'first'}"
    with _started(config, origin) as (pipeline, profile):
        for _ in range(warmup):
            pipeline.wait_for_frames(5000)
        convert = _Convert(profile, origin, filtered=True)
        got: list[RGBDFrame] = []
        for _ in range(3 * frames):
            item = convert(pipeline.wait_for_frames(5000), len(got))
            if item is not None:
                got.append(item[1])
            if len(got) == frames:
                break
        serial = _serial(profile)
    if not got:
        raise FrameError(f"{origin}: delivered no frame with both depth and colour")
    return fuse_static(got), serial


def record_live(
    out: Path, seconds: float, serial: str | None = None, width: int = 1280, height: int = 720
) -> Path:
    """Record a live RealSense into ``out`` (``.db3``) for ``seconds``; written beside, renamed.

    Raises:
        NoCameraError: none is connected, or not the one with ``serial``.
    """
    _check_out(out)
    config = _live_config(serial, width, height, 30)
    with replacing(out) as tmp:
        config.enable_record_to_file(str(tmp))
        with _started(config, f"realsense:{serial or 'first'}"):
            time.sleep(seconds)
    return out


def _check_out(out: Path) -> None:
    if out.suffix != ".db3":
        raise FrameError(f"{out}: this SDK records ROS 2 bags: the file must end in .db3")
    out.parent.mkdir(parents=True, exist_ok=True)


def _stream(
    sensor: rs.software_sensor, kind: rs.stream, uid: int, frame: RGBDFrame, fmt: rs.format
) -> rs.stream_profile:
    c = frame.camera
    k = rs.intrinsics()
    k.width, k.height, k.fx, k.fy, k.ppx, k.ppy = c.width, c.height, c.fx, c.fy, c.cx, c.cy
    k.model = rs.distortion.brown_conrady
    k.coeffs = list(c.distortion or [0.0] * 5)
    s = rs.video_stream()
    s.type, s.index, s.uid, s.width, s.height, s.fps = kind, 0, uid, c.width, c.height, 30
    s.bpp = 2 if fmt == rs.format.z16 else 3
    s.fmt, s.intrinsics = fmt, k
    return sensor.add_video_stream(s)


def record_frames(frames: Sequence[RGBDFrame], out: Path, serial: str = "software") -> Path:
    """Write frames into a RealSense recording (``.db3``) through the SDK's software device.

    The file is what a camera would have recorded: the same SDK plays it back, so everything
    downstream of :func:`read_recording` is the live path. Depth goes in as millimetres.
    """
    _check_out(out)
    with replacing(out) as tmp:
        _push(frames, tmp, serial)
        gc.collect()  # the SDK finishes the file only when the last reference to its device goes
    return out


def _push(frames: Sequence[RGBDFrame], path: Path, serial: str) -> None:
    """Record ``frames`` into ``path``; every SDK object is local, so all are released here."""
    device = rs.software_device()
    device.register_info(rs.camera_info.serial_number, serial)
    device.register_info(rs.camera_info.name, "twinservo software device")
    d_sensor, c_sensor = device.add_sensor("Depth"), device.add_sensor("Color")
    d_prof = _stream(d_sensor, rs.stream.depth, 0, frames[0], rs.format.z16)
    c_prof = _stream(c_sensor, rs.stream.color, 1, frames[0], rs.format.rgb8)
    d_sensor.add_read_only_option(rs.option.depth_units, 0.001)
    identity = rs.extrinsics()
    identity.rotation, identity.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0, 0]
    d_prof.register_extrinsics_to(c_prof, identity)  # the frames are registered already
    recorder = rs.recorder(str(path), device)
    sync = rs.syncer()
    d_sensor.open(d_prof)
    c_sensor.open(c_prof)
    d_sensor.start(sync)
    c_sensor.start(sync)
    for i, f in enumerate(frames):
        mm = np.nan_to_num(f.depth * 1000.0, nan=0.0)
        pixels = (
            (d_sensor, d_prof, np.round(mm).clip(0, 65535).astype(np.uint16), 2),
            (c_sensor, c_prof, np.ascontiguousarray(f.color), 3),
        )
        for sensor, prof, img, bpp in pixels:
            sw = rs.software_video_frame()
            sw.pixels, sw.bpp, sw.stride = img, bpp, f.camera.width * bpp
            sw.timestamp = f.timestamp * 1000.0 if f.timestamp else i * 1000.0 / 30
            sw.domain, sw.frame_number = rs.timestamp_domain.system_time, i
            sw.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(sw)
    for sensor in (d_sensor, c_sensor):
        sensor.stop()
        sensor.close()
    del recorder
