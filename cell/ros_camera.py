"""The cell's RGB-D camera on the ROS 2 graph, published as realsense-ros publishes a RealSense.

``cell serve --camera`` starts this in a process of its own (rendering and the sensor model
take a core's worth at 15 Hz; the physics must keep its own): the server sends it the world's
joint positions at the camera's rate through a pipe, and it renders them, passes them
through the D400 model (:mod:`cell.camera`) and publishes, over rmw_zenoh's keys and
attachments, with graph tokens so ``ros2 topic list`` sees them:

- ``/<ns>/color/image_raw``: ``sensor_msgs/Image``, ``rgb8``;
- ``/<ns>/aligned_depth_to_color/image_raw``: ``sensor_msgs/Image``, ``16UC1`` millimetres;
- ``/<ns>/color/camera_info``: ``sensor_msgs/CameraInfo`` of the colour imager.

All three of a frame carry the same stamp (the wall clock when its state was taken), as
realsense-ros's aligned depth carries its colour frame's. The world's truth (the camera's
pose among it) is never published.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
from multiprocessing.connection import Connection

import numpy as np
from zenoh import Encoding

from drivers.bus import BusConfig, open_session
from drivers.graph import Node
from drivers.protocol import (
    CAMERA_INFO,
    IMAGE,
    Attachment,
    encode_camera_info,
    encode_image,
    topic_key,
)
from perception.ros_camera import COLOR, DEPTH, INFO  # the topics the stack reads

from .camera import Noise, View, camera_json, placed, sensor_colour, sensor_depth
from .world import WorldSpec

FRAME_ID = "camera_color_optical_frame"


def publish(world: WorldSpec, cfg: BusConfig, width: int, height: int, states: Connection) -> None:
    """The camera process: render and publish each state received, until ``None`` comes."""
    view = View(world, placed(world), width, height)
    cam = camera_json(width, height)
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    rng, noise = np.random.default_rng(), Noise()
    with open_session(cfg, listen=False) as session:
        node = Node(session, cfg, "camera")
        pubs = []
        for topic, msgtype in ((COLOR, IMAGE), (DEPTH, IMAGE), (INFO, CAMERA_INFO)):
            gid = node.endpoint("MP", topic, msgtype).gid
            key = topic_key(topic, msgtype, cfg.domain, cfg.namespace, cfg.distro)
            pubs.append((session.declare_publisher(key, encoding=Encoding.APPLICATION_CDR), gid))
        seq = 1
        while (state := states.recv()) is not None:
            while states.poll():  # only the newest state: a slow render skips, never lags
                if (state := states.recv()) is None:
                    break
            if state is None:
                break
            qpos, stamp = state
            rgb, depth = view.render(qpos)
            payloads = (
                encode_image(sensor_colour(rgb, rng, noise), "rgb8", stamp, FRAME_ID, cfg.distro),
                encode_image(
                    sensor_depth(depth, cam["fx"], rng, noise), "16UC1", stamp, FRAME_ID, cfg.distro
                ),
                encode_camera_info(width, height, K, stamp, FRAME_ID, cfg.distro),
            )
            for (pub, gid), payload in zip(pubs, payloads, strict=True):
                pub.put(payload, attachment=Attachment(seq, stamp, gid).pack())
            seq += 1
        for pub, _ in pubs:
            pub.undeclare()
        node.undeclare()
    view.close()


class CameraProcess:
    """The camera's process and the thread that feeds it the world's state at ``rate`` Hz.

    Args:
        world: the cell's world (the camera's placement among it).
        cfg: the bus the camera publishes on (its namespace the camera's).
        state: returns the world's joint positions now.
        rate: frames per second asked for; a render slower than that lowers it.
        width, height: the images [px].
    """

    def __init__(
        self, world: WorldSpec, cfg: BusConfig, state, rate: float, width: int, height: int
    ) -> None:
        self._send, receive = multiprocessing.get_context("spawn").Pipe()
        self._process = multiprocessing.get_context("spawn").Process(
            target=publish, args=(world, cfg, width, height, receive), daemon=True
        )
        self._state, self._period = state, 1.0 / rate
        self._stop = threading.Event()
        self._feeder = threading.Thread(target=self._feed, name="camera-feed", daemon=True)

    def __enter__(self) -> CameraProcess:
        self._process.start()
        self._feeder.start()
        return self

    def _feed(self) -> None:
        while not self._stop.wait(self._period):
            try:
                self._send.send((self._state(), time.time_ns()))
            except OSError:  # the camera's process is gone: nothing more to feed
                return

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._feeder.join()
        try:
            self._send.send(None)
        except OSError:
            pass
        self._process.join(10)
        if self._process.is_alive():
            self._process.kill()
