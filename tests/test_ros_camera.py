"""A camera on the ROS 2 graph: the cell's publishes as realsense-ros does; perception reads it."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from perception.rgbd import FrameError
from perception.ros_camera import decode_image, decode_info, read_frames

from .conftest import run_twin

STORE = get_typestore(Stores.ROS2_JAZZY)
IMAGE, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"


def _header(stamp_ns: int = 5_000_000_007):
    t = STORE.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return STORE.types["std_msgs/msg/Header"](stamp=t, frame_id="camera_color_optical_frame")


def _image(data: np.ndarray, encoding: str, width: int, height: int, step: int, big=False):
    msg = STORE.types[IMAGE](
        header=_header(), height=height, width=width, encoding=encoding,
        is_bigendian=int(big), step=step, data=np.ascontiguousarray(data).view(np.uint8).ravel(),
    )  # fmt: skip
    return bytes(STORE.serialize_cdr(msg, IMAGE))


def _info(model: str, d: list[float]):
    msg = STORE.types[INFO](
        header=_header(), height=480, width=640, distortion_model=model, d=np.array(d),
        k=np.array([615.0, 0, 321.5, 0, 616.0, 242.5, 0, 0, 1]), r=np.eye(3).ravel(),
        p=np.zeros(12), binning_x=0, binning_y=0,
        roi=STORE.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )  # fmt: skip
    return bytes(STORE.serialize_cdr(msg, INFO))


def test_images_and_camera_info_decode_as_realsense_ros_writes_them() -> None:
    """Images and CameraInfo as realsense-ros writes them decode to what was written.

    rgb8 and bgr8 give the same RGB; 16UC1 little- and big-endian the same millimetres; a
    padded row (step past the width) is cut; CameraInfo gives K and plumb_bob's distortion.
    """
    rgb = np.arange(4 * 3 * 3, dtype=np.uint8).reshape(4, 3, 3)
    got, stamp = decode_image(_image(rgb, "rgb8", 3, 4, 9), "/c/color")
    assert np.array_equal(got, rgb) and stamp == 5_000_000_007
    got, _ = decode_image(_image(rgb[..., ::-1], "bgr8", 3, 4, 9), "/c/color")
    assert np.array_equal(got, rgb)
    mm = np.array([[0, 700, 65535], [1, 2, 3]], dtype=np.uint16)
    got, _ = decode_image(_image(mm.astype("<u2"), "16UC1", 3, 2, 6), "/c/depth")
    assert got.dtype == np.uint16 and np.array_equal(got, mm)
    got, _ = decode_image(_image(mm.astype(">u2"), "16UC1", 3, 2, 6, big=True), "/c/depth")
    assert np.array_equal(got, mm)
    padded = np.zeros((2, 4), dtype="<u2")
    padded[:, :3] = mm
    got, _ = decode_image(_image(padded, "16UC1", 3, 2, 8), "/c/depth")
    assert np.array_equal(got, mm)
    cam = decode_info(_info("plumb_bob", [0.1, -0.05, 0.001, 0.002, 0.0]), "/c/info")
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (
        615.0, 616.0, 321.5, 242.5, 640, 480
    )  # fmt: skip
    assert cam.distortion == [0.1, -0.05, 0.001, 0.002, 0.0] and cam.depth_scale == 1000.0
    assert decode_info(_info("plumb_bob", [0.0] * 5), "/c/info").distortion is None


@pytest.mark.parametrize(
    ("raw", "says"),
    [
        (_image(np.zeros(12, np.float32), "32FC1", 3, 4, 12), "encoding '32FC1'"),
        (_image(np.zeros(10, np.uint8), "rgb8", 3, 4, 9), "10 bytes (step 9) for a 3x4 rgb8"),
        (b"\x00\x01\x00\x00garbage", "not a sensor_msgs/msg/Image"),
    ],
)
def test_an_image_that_cannot_be_read_is_one_error_naming_the_topic(raw: bytes, says: str) -> None:
    with pytest.raises(FrameError, match="/cam/color/image_raw: ") as err:
        decode_image(raw, "/cam/color/image_raw")
    assert says in str(err.value)


def test_a_fisheye_camera_info_is_refused() -> None:
    with pytest.raises(FrameError, match="/c/info: distortion model 'equidistant'"):
        decode_info(_info("equidistant", [0.1, 0.0, 0.0, 0.0]), "/c/info")


def test_no_router_and_no_camera_are_one_line_each(tmp_path) -> None:
    """No router at the endpoint, or a router without the camera: one line each.

    The first names the endpoint, the second the three topics; from the command line, exit 2.
    """
    from control.embedded import free_loopback_endpoint
    from drivers.bus import BusConfig, open_session

    endpoint = free_loopback_endpoint()
    with pytest.raises(FrameError, match=f"{endpoint}: no zenoh router there"):
        read_frames("/camera", endpoint, timeout=1.0)
    proc = run_twin("capture", "--ros-camera", "/camera", "--ros-endpoint", endpoint,
                    "--out", str(tmp_path / "cap"), "--rerun", "off")  # fmt: skip
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "no zenoh router there" in proc.stderr
    with open_session(BusConfig(endpoint=endpoint), listen=True):
        with pytest.raises(FrameError) as err:
            read_frames("/cam", endpoint, timeout=1.0)
    assert str(err.value).startswith(
        "nothing on /cam/color/image_raw, /cam/aligned_depth_to_color/image_raw, "
        f"/cam/color/camera_info within 1 s at {endpoint}"
    )
    proc = run_twin("capture", "--ros-camera", "/camera", "--rgbd", str(tmp_path), "--out",
                    str(tmp_path / "cap"))  # fmt: skip
    assert proc.returncode == 2 and "give exactly one of" in proc.stderr


def test_the_cells_camera_publishes_what_rosbags_decodes_and_perception_reads() -> None:
    """The cell's camera straight down at the bare table from 0.70 m, at 640x480, 10 Hz.

    On rmw_zenoh's keys (Jazzy's type hash) and with its 33-byte attachment: colour ``rgb8``,
    depth ``16UC1`` whose median over the centre is 700 mm, a CameraInfo whose K is the
    42.5 deg D435 colour imager's (fx = 240 / tan 21.25 deg, cx = 319.5) and no distortion,
    the three of a frame under one stamp, and graph tokens for the three publishers.
    perception.ros_camera then reads paired frames with the same K and depth.
    """
    from cell.ros_camera import CameraProcess
    from cell.world import CameraPlacement, Cell, WorldSpec
    from control.embedded import free_loopback_endpoint
    from drivers.bus import BusConfig, open_session
    from drivers.graph import read_graph

    world = WorldSpec(
        camera=CameraPlacement(position=(0.55, -0.2, 0.58), look_at=(0.5505, -0.2, -0.12))
    )
    cell = Cell(world)
    endpoint = free_loopback_endpoint()
    cfg = BusConfig(endpoint=endpoint, namespace="camera")
    raw: dict[str, list[tuple[bytes, bytes]]] = {}
    got = threading.Event()
    hashes = {t: STORE.hash_rihs01(t) for t in (IMAGE, INFO)}
    keys = {
        "color": f"0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/{hashes[IMAGE]}",
        "depth": "0/camera/aligned_depth_to_color/image_raw/sensor_msgs::msg::dds_::Image_/"
        + hashes[IMAGE],
        "info": f"0/camera/color/camera_info/sensor_msgs::msg::dds_::CameraInfo_/{hashes[INFO]}",
    }

    def keep(name: str):
        def store(sample: zenoh.Sample) -> None:
            raw.setdefault(name, []).append(
                (sample.payload.to_bytes(), sample.attachment.to_bytes())
            )
            if all(len(raw.get(n, [])) >= 2 for n in keys):
                got.set()

        return store

    with open_session(cfg, listen=True) as hub:
        subs = [hub.declare_subscriber(k, keep(n)) for n, k in keys.items()]
        with CameraProcess(world, cfg, lambda: cell.data.qpos.copy(), 10.0, 640, 480):
            assert got.wait(60), {n: len(v) for n, v in raw.items()}
            time.sleep(0.3)
            graph = read_graph(hub, 0)
            frames = read_frames("/camera", endpoint, count=2)
        for s in subs:
            s.undeclare()
    color = STORE.deserialize_cdr(raw["color"][0][0], IMAGE)
    depth = STORE.deserialize_cdr(raw["depth"][0][0], IMAGE)
    info = STORE.deserialize_cdr(raw["info"][0][0], INFO)
    assert (color.encoding, color.width, color.height, color.step) == ("rgb8", 640, 480, 1920)
    assert (depth.encoding, depth.step, depth.is_bigendian) == ("16UC1", 1280, 0)
    mm = np.frombuffer(bytes(depth.data), "<u2").reshape(480, 640)
    assert np.median(mm[190:290, 270:370]) == pytest.approx(700, abs=2)
    f = 240 / math.tan(math.radians(42.5 / 2))
    assert np.allclose(info.k, [f, 0, 319.5, 0, f, 239.5, 0, 0, 1]) and not np.any(info.d)
    assert color.header.stamp == depth.header.stamp == info.header.stamp
    assert all(len(a) == 33 for pairs in raw.values() for _, a in pairs)
    published = {e.topic for e in graph if e.kind == "MP"}
    assert {"/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw",
            "/camera/color/camera_info"} <= published  # fmt: skip
    assert len(frames) == 2 and frames[0].camera.fx == pytest.approx(f)
    assert np.nanmedian(frames[0].depth[190:290, 270:370]) == pytest.approx(0.700, abs=0.002)
