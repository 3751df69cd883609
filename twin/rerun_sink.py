"""Where a telemetry stream goes: a saved .rrd, a loopback gRPC server or a spawned viewer.

This module owns the rerun recording stream and the processes behind it (the gRPC server of
``--rerun serve``); what is logged on the stream is the business of ``twin.telemetry`` and
``control.telemetry``. rerun is imported only when a real sink is chosen.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from perception.files import durable_replace


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class TelemetryError(RuntimeError):
    """A telemetry sink cannot be opened (no display for spawn, rerun CLI missing)."""


@dataclass
class Stream:
    """An open recording stream, with the .rrd it writes or the server it feeds."""

    rec: object  # rerun.RecordingStream
    path: Path | None = None
    server: subprocess.Popen | None = None

    def close(self) -> None:
        """Flush everything to the sinks and stop a server we started."""
        self.rec.flush()
        self.rec.disconnect()
        if self.server is not None:
            os.killpg(self.server.pid, signal.SIGTERM)
            self.server.wait(5)


def open_stream(mode: str, run_dir: Path, app: str) -> Stream | None:
    """The stream ``--rerun`` names, or None for ``off``.

    ``save`` (``run_dir/<app>.rrd``) or a ``.rrd`` path; ``serve`` (a loopback-only gRPC
    server a viewer connects to); ``spawn`` (a viewer, where there is a display).

    Raises:
        TelemetryError: an unknown mode, spawn without a display, or the rerun CLI missing for
            serve.
    """
    if mode == "off":
        return None
    if mode not in ("save", "serve", "spawn") and not mode.endswith(".rrd"):
        raise TelemetryError(f"--rerun {mode!r}: use spawn, serve, save, FILE.rrd or off")
    import rerun as rr

    rec = rr.RecordingStream(f"twinservo_{app}", recording_id=f"{app}-{time.time_ns()}")
    if mode == "save" or mode.endswith(".rrd"):
        path = run_dir / f"{app}.rrd" if mode == "save" else Path(mode)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
        return Stream(rec, path)
    if mode == "spawn":
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise TelemetryError(
                "--rerun spawn needs a display (none here): use --rerun save "
                "or --rerun serve and open the viewer elsewhere"
            )
        rec.spawn()
        return Stream(rec)
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(exe).exists():
        raise TelemetryError("--rerun serve needs the rerun CLI (pip's rerun-sdk provides it)")
    port = free_port()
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
    return Stream(rec, server=server)


@contextmanager
def stream_session(mode: str, run_dir: Path, app: str) -> Iterator[Stream | None]:
    """A stream for one run; a saved .rrd reaches its final place only if the run succeeds.

    With ``save`` or a ``.rrd`` path, the recording is written beside the run folder under a
    temporary name and renamed in at the end, so a failed run leaves no half-written file and
    no run folder behind. Whoever logs on the stream must be done when the body ends.
    """
    final = (
        run_dir / f"{app}.rrd"
        if mode == "save"
        else (Path(mode) if mode.endswith(".rrd") else None)
    )
    if final is None:
        stream = open_stream(mode, run_dir, app)
        try:
            yield stream
        finally:
            if stream is not None:
                stream.close()
        return
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    partial = run_dir.parent / f".{run_dir.name}.{app}.{os.getpid()}.partial.rrd"
    stream = open_stream(str(partial), run_dir, app)
    assert stream is not None
    try:
        try:
            yield stream
        finally:
            stream.close()
        final.parent.mkdir(parents=True, exist_ok=True)
        durable_replace(partial, final)
        stream.path = final
    finally:
        partial.unlink(missing_ok=True)
