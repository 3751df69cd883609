"""Bus round trip: command -> joint state between two processes on loopback.

Usage: .venv/bin/python bench/bus.py [--messages 10000] [--json bench/results/bus.json]

`echo` row: the wire alone. A second process stands in for the driver: it decodes each command
(rosbags CDR), validates and clamps it with the driver's safety layer, and answers at once with
an encoded JointState; the first times command put -> state received. Target: median <= 0.3 ms,
p99 <= 2 ms. `sustained` row: commands published back to back for 2 s, states received per
second. `driver` row: the real `drivers serve` loop (mock, 100 Hz): command put -> first state
that reflects it, which includes waiting for the driver's next cycle.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from drivers.bus import BusConfig, open_session  # noqa: E402
from drivers.limits import LARM_HOME, LARM_LIMITS  # noqa: E402
from drivers.protocol import (  # noqa: E402
    Attachment,
    decode_command,
    decode_state,
    encode_command,
    encode_state,  # noqa: E402
)
from drivers.safety import clamp_command  # noqa: E402

NAMES = tuple(j.name for j in LARM_LIMITS)
HOME = np.array(LARM_HOME)


def echo(endpoint: str) -> None:
    """The driver stand-in: decode, clamp, answer with a state."""
    cfg = BusConfig(endpoint=endpoint)
    with open_session(cfg, listen=True) as s:
        pub = s.declare_publisher(cfg.state_key, express=True)
        q = HOME.copy()

        def on_cmd(sample) -> None:
            cmd = decode_command(sample.payload.to_bytes())
            applied = clamp_command(cmd.names, cmd.position, q, LARM_LIMITS, 0.08)
            state = encode_state(NAMES, applied.position, np.zeros(6), cmd.stamp_ns)
            att = sample.attachment.to_bytes() if sample.attachment else None
            try:
                pub.put(state, attachment=att)
            except zenoh.ZError:  # the flood of the sustained run outlives the session
                pass

        sub = s.declare_subscriber(cfg.command_key, on_cmd)
        print("ready", flush=True)
        sys.stdin.read()  # until the parent closes our stdin
        sub.undeclare()


def _client(endpoint: str):
    cfg = BusConfig(endpoint=endpoint)
    s = open_session(cfg, listen=False)
    got = threading.Event()
    box: dict = {}

    def on_state(sample) -> None:
        box["t"] = time.perf_counter()
        box["msg"] = decode_state(sample.payload.to_bytes())
        box["n"] = box.get("n", 0) + 1
        got.set()

    s.declare_subscriber(cfg.state_key, on_state)
    pub = s.declare_publisher(cfg.command_key, express=True)
    return s, pub, got, box


def ping_pong(endpoint: str, n: int) -> dict:
    """Sequential round trips [ms]."""
    s, pub, got, box = _client(endpoint)
    gid = os.urandom(16)
    times = []
    for i in range(n + 200):
        got.clear()
        t = time.perf_counter()
        pub.put(
            encode_command(NAMES, HOME + 1e-4 * (i % 10), 0.08, i),
            attachment=Attachment(i, time.time_ns(), gid).pack(),
        )
        if not got.wait(1.0):
            raise RuntimeError(f"no answer to message {i}")
        if i >= 200:
            times.append((box["t"] - t) * 1000)
    rate = sustained(pub, box, gid)
    s.close()
    return {
        "median_ms": float(np.median(times)),
        "p99_ms": float(np.percentile(times, 99)),
        "max_ms": float(np.max(times)),
        "messages": n,
        "sustained_per_s": rate,
    }


def sustained(pub, box: dict, gid: bytes, seconds: float = 2.0) -> float:
    """Commands back to back; states received per second."""
    start_n = box.get("n", 0)
    t0 = time.perf_counter()
    i = 0
    while time.perf_counter() - t0 < seconds:
        pub.put(
            encode_command(NAMES, HOME, 0.08, i),
            attachment=Attachment(10**6 + i, time.time_ns(), gid).pack(),
        )
        i += 1
    time.sleep(0.2)
    return (box.get("n", 0) - start_n) / seconds


def driver_latency(n: int = 100) -> dict:
    """Command put -> first state that moved, through the real driver loop [ms]."""
    from control.embedded import embedded_mock, free_loopback_endpoint
    from drivers.client import BusDriver

    cfg = BusConfig(endpoint=free_loopback_endpoint())
    times = []
    with embedded_mock(HOME, cfg), BusDriver(cfg) as client:
        rng = np.random.default_rng(0)
        for i in range(n):
            # the watchdog has held the arm, so it is still; the jitter samples every phase
            # of the driver's 10 ms cycle
            time.sleep(0.15 + rng.uniform(0, 0.01))
            before = client.read_state()
            t = time.perf_counter()
            client.send_command(NAMES, before + (1e-3 if i % 2 == 0 else -1e-3), 0.08)
            while np.abs(client.read_state() - before).max() < 1e-7:
                time.sleep(0.0002)
            times.append((time.perf_counter() - t) * 1000)
    return {
        "median_ms": float(np.median(times)),
        "p99_ms": float(np.percentile(times, 99)),
        "max_ms": float(np.max(times)),
        "messages": n,
    }


def table(result: dict) -> str:
    """The printed table of a result."""
    wire, drv = result["echo"], result["driver_loop"]
    return "\n".join(
        [
            "bus round trip, two processes on loopback",
            f"{'path':>28} {'median ms':>10} {'p99 ms':>8} {'max ms':>8} {'n':>6}  target",
            f"{'echo (codec + safety + wire)':>28} {wire['median_ms']:10.3f} "
            f"{wire['p99_ms']:8.3f} {wire['max_ms']:8.2f} {wire['messages']:6d}  "
            "median <= 0.3, p99 <= 2",
            f"{'driver loop (mock, 100 Hz)':>28} {drv['median_ms']:10.3f} {drv['p99_ms']:8.3f} "
            f"{drv['max_ms']:8.2f} {drv['messages']:6d}  (one 10 ms cycle at most)",
            f"sustained: {wire['sustained_per_s']:.0f} command->state round trips per second",
        ]
    )


def main() -> None:
    """Run the benchmark, print the table and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=10_000)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "bus.json")
    parser.add_argument("--echo", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.echo)
        return
    from control.embedded import free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    proc = subprocess.Popen(
        [sys.executable, __file__, "--echo", endpoint],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        wire = ping_pong(endpoint, args.messages)
    finally:
        proc.stdin.close()
        proc.wait(10)
    drv = driver_latency()
    result = {"benchmark": "bus", "echo": wire, "driver_loop": drv}
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
