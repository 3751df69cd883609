"""Where a command's RGB-D frames come from: a folder, a RealSense (live or recorded), or ROS.

``--ros-camera NAMESPACE`` reads a camera on another host through its ROS 2 topics
(realsense-ros's, or the simulated cell's), over the zenoh router at ``--ros-endpoint``.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from perception import PerceptionError
from perception.rgbd import RGBDFrame, is_scene_folder, load_folder

from .errors import OptionError


class Source(NamedTuple):
    """Frames of one scene and the name its outputs go under."""

    name: str
    origin: str  # for messages: the folder, the recording, ``realsense:SERIAL``
    frames: list[RGBDFrame]
    serial: str | None  # the camera's, when the frames came through the SDK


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


#: Where rmw_zenohd listens unless told otherwise.
ROUTER = "tcp/127.0.0.1:7447"


class SourceChoice(NamedTuple):
    """What the user asked for: exactly one of the four."""

    rgbd: Path | None = None
    realsense: bool = False
    serial: str | None = None
    recording: Path | None = None
    ros_camera: str | None = None
    ros_endpoint: str = ROUTER

    def check(self) -> None:
        """Raises OptionError unless exactly one source is chosen."""
        chosen = [self.rgbd is not None, self.realsense, self.recording is not None,
                  self.ros_camera is not None]  # fmt: skip
        if sum(chosen) != 1:
            raise OptionError("give exactly one of --rgbd, --realsense, --recording, --ros-camera")


def read(choice: SourceChoice, folder: Path | None = None) -> Source:
    """The frames of ``folder`` (for --rgbd) or of the camera or recording chosen.

    Raises:
        PerceptionError: unreadable input, nothing on the ROS topics;
            perception.realsense.NoCameraError: no camera.
    """
    if folder is not None:
        return Source(folder.name, str(folder), load_folder(folder), None)
    from perception import realsense

    if choice.recording is not None:
        frames, serial = realsense.read_recording(choice.recording)
        return Source(choice.recording.stem, str(choice.recording), frames, serial)
    if choice.ros_camera is not None:
        from perception.ros_camera import read_fused

        frame = read_fused(choice.ros_camera, choice.ros_endpoint)
        name = "ros-" + (choice.ros_camera.strip("/").replace("/", "-") or "camera")
        return Source(name, f"{choice.ros_camera} at {choice.ros_endpoint}", [frame], None)
    frame, serial = realsense.read_live(choice.serial)
    return Source(f"realsense-{serial}", frame.source, [frame], serial)
