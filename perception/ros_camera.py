"""RGB-D frames from a camera on the ROS 2 graph: realsense-ros's topics over rmw_zenoh.

A RealSense on another host (realsense-ros's node, or the simulated cell's camera) publishes
colour (``rgb8`` or ``bgr8``), depth aligned to it (``16UC1``, millimetres) and the colour
imager's ``CameraInfo``::

    <ns>/color/image_raw  <ns>/aligned_depth_to_color/image_raw  <ns>/color/camera_info

(realsense-ros 4.x puts them under ``/camera/camera``: pass that as the namespace; its aligned
depth needs ``align_depth.enable:=true``). They are read as rmw_zenoh carries them: a zenoh
client of the router at ``endpoint`` (rmw_zenohd, or ``cell serve``) subscribes to
``<domain>/<ns>/<topic>/<DDS type>/*``, the last chunk (the type hash, which differs between
ROS 2 distributions) left open. Colour and depth are paired by their header stamps, and the
``count`` pairs are fused into one frame, the per-pixel median of the depths, as a live
RealSense's are.
"""

from __future__ import annotations

import threading
import time
from functools import cache

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

from .realsense import fuse_static
from .rgbd import CameraJson, FrameError, RGBDFrame, validate_frame

COLOR, DEPTH, INFO = "color/image_raw", "aligned_depth_to_color/image_raw", "color/camera_info"
IMAGE, CAMERA_INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
#: Colour and depth whose stamps are this close are one frame [s] (a third of a 30 Hz period).
PAIR_S = 0.011
#: Depth in ``16UC1`` is in millimetres (REP 118): units per metre.
DEPTH_SCALE = 1000.0


@cache
def _store():
    """The ROS 2 message definitions (Image and CameraInfo are the same in every distro)."""
    return get_typestore(Stores.ROS2_JAZZY)


def topic_keys(namespace: str, domain: int = 0) -> dict[str, str]:
    """The zenoh key expression of each of the camera's three topics."""

    def key(topic: str, msgtype: str) -> str:
        pkg, kind, name = msgtype.split("/")
        parts = [str(domain), namespace.strip("/"), topic, f"{pkg}::{kind}::dds_::{name}_", "*"]
        return "/".join(p for p in parts if p)

    return {COLOR: key(COLOR, IMAGE), DEPTH: key(DEPTH, IMAGE), INFO: key(INFO, CAMERA_INFO)}


def _decode(raw: bytes, msgtype: str, where: str):
    try:
        return _store().deserialize_cdr(raw, msgtype)
    except Exception as err:  # rosbags raises assorted errors on truncated or garbled bytes
        raise FrameError(f"{where}: not a {msgtype} ({len(raw)} bytes): {err}") from None


def stamp_ns(msg) -> int:
    """A message header's stamp [ns]."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def decode_image(raw: bytes, where: str) -> tuple[np.ndarray, int]:
    """An Image's pixels and stamp: (H, W, 3) uint8 RGB, or (H, W) uint16 depth units.

    Raises:
        FrameError: not an Image, an encoding other than rgb8, bgr8, 16UC1 or mono16, or
            fewer bytes than its size says; the message names ``where`` (the topic).
    """
    m = _decode(raw, IMAGE, where)
    channels = {"rgb8": 3, "bgr8": 3, "16UC1": 1, "mono16": 1}.get(m.encoding)
    if channels is None:
        raise FrameError(
            f"{where}: encoding {m.encoding!r}; expected rgb8 or bgr8 colour, 16UC1 depth"
        )
    size = 1 if channels == 3 else 2
    row = m.width * channels * size
    if m.step < row or len(m.data) < m.step * m.height:
        raise FrameError(
            f"{where}: {len(m.data)} bytes (step {m.step}) for a {m.width}x{m.height} "
            f"{m.encoding} image"
        )
    rows = np.asarray(m.data[: m.step * m.height]).reshape(m.height, m.step)[:, :row]
    if channels == 3:
        pixels = rows.reshape(m.height, m.width, 3)
        return (pixels[..., ::-1] if m.encoding == "bgr8" else pixels).copy(), stamp_ns(m)
    order = ">" if m.is_bigendian else "<"
    depth = np.ascontiguousarray(rows).view(f"{order}u2").reshape(m.height, m.width)
    return depth.astype(np.uint16), stamp_ns(m)


def decode_info(raw: bytes, where: str) -> CameraJson:
    """The colour imager's intrinsics and distortion from a CameraInfo (depth in millimetres).

    Raises:
        FrameError: not a CameraInfo, or a distortion model other than plumb_bob or
            rational_polynomial (OpenCV's coefficients), or an unusable K.
    """
    m = _decode(raw, CAMERA_INFO, where)
    d = [float(v) for v in m.d]
    if any(d) and m.distortion_model not in ("plumb_bob", "rational_polynomial"):
        raise FrameError(
            f"{where}: distortion model {m.distortion_model!r}; expected plumb_bob or "
            "rational_polynomial"
        )
    k = [float(v) for v in m.k]
    try:
        return CameraJson(
            width=m.width, height=m.height, fx=k[0], fy=k[4], cx=k[2], cy=k[5],
            depth_scale=DEPTH_SCALE, distortion=d if any(d) else None,
        )  # fmt: skip
    except ValueError as err:
        raise FrameError(f"{where}: unusable intrinsics: {err}") from None


def _session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        first = str(err).split(" at /")[0].strip()
        raise FrameError(f"{endpoint}: no zenoh router there ({first})") from None


def read_frames(
    namespace: str, endpoint: str, count: int = 5, timeout: float = 10.0, domain: int = 0
) -> list[RGBDFrame]:
    """``count`` frames of the camera at ``namespace``, colour and depth paired by stamp.

    Raises:
        FrameError: no router at ``endpoint``; nothing (or no pair) on a topic within
            ``timeout`` seconds (the message names the topics); a message that does not decode.
    """
    keys = topic_keys(namespace, domain)
    got: dict[str, list[bytes]] = {COLOR: [], DEPTH: [], INFO: []}
    lock, done = threading.Lock(), threading.Event()
    colours: list[tuple[np.ndarray, int]] = []
    depths: dict[int, np.ndarray] = {}

    def on(topic: str):
        def store(sample: zenoh.Sample) -> None:
            with lock:
                got[topic] = [*got[topic][-2 * count :], sample.payload.to_bytes()]
                if len(got[COLOR]) >= count and len(got[DEPTH]) >= count and got[INFO]:
                    done.set()

        return store

    where = {t: f"{namespace.rstrip('/')}/{t}" for t in keys}
    with _session(endpoint) as session:
        subs = [session.declare_subscriber(keys[t], on(t)) for t in keys]
        deadline = time.monotonic() + timeout
        frames: list[RGBDFrame] = []
        while len(frames) < count:
            if not done.wait(max(0.0, deadline - time.monotonic())):
                with lock:
                    missing = [where[t] for t in keys if not got[t]]
                what = f"nothing on {', '.join(missing)}" if missing else "no colour-depth pair"
                raise FrameError(
                    f"{what} within {timeout:.0f} s at {endpoint} (ROS domain {domain}); is "
                    "the camera node running and publishing aligned depth?"
                )
            with lock:
                raw = {t: list(v) for t, v in got.items()}
                got[COLOR], got[DEPTH] = [], []
                done.clear()
            camera = decode_info(raw[INFO][-1], where[INFO])
            colours += [decode_image(r, where[COLOR]) for r in raw[COLOR]]
            depths |= dict(
                (stamp, pixels)
                for pixels, stamp in (decode_image(r, where[DEPTH]) for r in raw[DEPTH])
            )
            frames = _paired(colours, depths, camera, namespace)[-count:]
        for sub in subs:
            sub.undeclare()
    return frames


def _paired(
    colours: list[tuple[np.ndarray, int]], depths: dict[int, np.ndarray], camera, namespace: str
) -> list[RGBDFrame]:
    """The frames of the colour images that have a depth image within PAIR_S of their stamp."""
    frames = []
    for k, (rgb, stamp) in enumerate(colours):
        near = min(depths, key=lambda s: abs(s - stamp), default=None)
        if near is None or abs(near - stamp) > PAIR_S * 1e9:
            continue
        origin = f"ros:{namespace.rstrip('/')}#{k}"
        frames.append(validate_frame(rgb, depths[near], camera, origin, stamp * 1e-9))
    return frames


def read_fused(
    namespace: str, endpoint: str, count: int = 5, timeout: float = 10.0, domain: int = 0
) -> RGBDFrame:
    """One frame of a still camera: :func:`read_frames`, fused."""
    return fuse_static(read_frames(namespace, endpoint, count, timeout, domain))
