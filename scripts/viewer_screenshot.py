"""Screenshot of a saved .rrd in rerun's web viewer, rendered by headless Chromium.

Usage: .venv/bin/python scripts/viewer_screenshot.py RUN.rrd OUT.png [--wait 60]

Needs Debian's ``chromium`` (``apt-get install chromium``; not part of the set-up: only the
README's picture is made this way). ``rerun --serve-web`` hosts the viewer and the recording on
loopback; Chromium draws it with SwiftShader (no GPU, no display) and the DevTools protocol takes
the picture once the viewer has had ``--wait`` seconds to load.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import websockets

VIEWER, GRPC, DEVTOOLS = 9090, 9876, 9222


def _tab() -> str:
    """The DevTools websocket of Chromium's first page, once it is up."""
    for _ in range(100):
        try:
            tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{DEVTOOLS}/json"))
            return next(t["webSocketDebuggerUrl"] for t in tabs if t["type"] == "page")
        except (OSError, StopIteration):
            time.sleep(0.2)
    raise RuntimeError("chromium's DevTools endpoint did not come up")


async def _shoot(url: str, wait: float) -> bytes:
    async with websockets.connect(_tab(), max_size=100_000_000) as ws:
        calls = 0

        async def call(method: str, **params) -> dict:
            nonlocal calls
            calls += 1
            await ws.send(json.dumps({"id": calls, "method": method, "params": params}))
            while (msg := json.loads(await ws.recv())).get("id") != calls:
                pass  # events
            return msg.get("result", {})

        await call("Page.enable")
        await call("Page.navigate", url=url)
        deadline = time.time() + wait
        while time.time() < deadline:
            try:
                await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                pass
        return base64.b64decode((await call("Page.captureScreenshot", format="png"))["data"])


def main() -> None:
    """Serve the recording, load it in Chromium, save the picture."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--wait", type=float, default=60.0, help="seconds to let the viewer load")
    args = parser.parse_args()
    if shutil.which("chromium") is None:
        sys.exit("error: chromium not found (apt-get install chromium)")
    if not args.rrd.is_file():
        sys.exit(f"error: {args.rrd}: not found")
    rerun = Path(sys.executable).with_name("rerun")
    server = subprocess.Popen(
        [
            str(rerun),
            "--serve-web",
            "--web-viewer-port",
            str(VIEWER),
            "--port",
            str(GRPC),
            str(args.rrd),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # `rerun` runs a binary child: stop the whole group
    )
    chrome = subprocess.Popen(
        [
            "chromium",
            "--headless=new",
            "--no-sandbox",
            "--disable-dev-shm-usage",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--ignore-gpu-blocklist",
            "--window-size=1600,900",
            f"--remote-debugging-port={DEVTOOLS}",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        proxy = f"rerun%2Bhttp%3A%2F%2Flocalhost%3A{GRPC}%2Fproxy"
        png = asyncio.run(_shoot(f"http://127.0.0.1:{VIEWER}/?url={proxy}", args.wait))
    finally:
        for proc in (chrome, server):
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(10)
    tmp = args.out.with_name(args.out.name + ".partial")
    tmp.write_bytes(png)
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
