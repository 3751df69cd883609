"""Pick-and-place cycles back to back, the driver and the controller separate processes.

Usage: .venv/bin/python bench/soak.py [--cycles 200] [--world sim|mock]
           [--json bench/results/soak.json] [--plot docs/soak.png]

``--world sim``: ``cell serve --camera`` of a scripted table (the white target box, a can, a
grey box and a ChArUco board) is the driver and the camera. This process is the controller:
it calibrates the camera once from the board (``twin calibrate --ros-camera``), then each
cycle captures the table (``twin capture --ros-camera``), picks the target, puts it down at
the other of two spots (``control pick --place``) and takes the arm home out of the camera's
view (``control home``). What each place put where becomes the next cycle's world. The
cell's world judges every cycle (its report, asked for with SIGUSR1): placed means the box
stands on the table within 5 mm of the asked point, upright (tilted 3 deg at most); its yaw
against the asked one is reported beside it (within 3 deg: ``turned_within``). A collision
is any step the robot touched something but the target. ``--world mock``: ``drivers serve
--driver mock`` and the example scene, the twin's scene after each place the next cycle's
(nothing sees the world: placed is the stack's word).

Per 10 cycles: placed, collisions, the median robot time of a cycle (pick, place and home),
the compute the arm waited for (wall minus robot time of the three), the capture's
time, each process's RSS (driver, camera, controller), the driver's watchdog holds ("no
command") and dropped commands (stale, duplicate and the rest), and the bus round trip's p99
(20 status queries to the driver). Targets: >= 196 of 200 placed, 0 collisions, 0 watchdog
holds, 0 dropped commands, each RSS within 5 % from cycle 10 on, robot time <= 10 s median,
compute wait <= 0.2 s per pick.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import typer  # noqa: E402

from bench.results_io import write_json  # noqa: E402
from control.cli import app as control  # noqa: E402
from control.embedded import free_loopback_endpoint  # noqa: E402
from drivers.bus import BusConfig, open_session  # noqa: E402
from twin.cli import app as twin  # noqa: E402
from twin.examples import EXAMPLE_SCENE  # noqa: E402

DROPS = (
    "malformed", "rejected", "duplicate", "out-of-order", "sequence-jump", "stale", "future",
    "not-holder", "hand-malformed", "hand-rejected", "hand-duplicate", "hand-out-of-order",
    "hand-sequence-jump", "hand-stale", "hand-future", "hand-not-holder",
)  # fmt: skip
WHITE = (0.95, 0.95, 0.95, 1.0)
#: The simulated cell's table: the box to move, two objects to keep clear of, the board.
WORLD = {
    "board": {"origin": [0.22, 0.45], "yaw_deg": 0},
    "objects": [
        {"id": "target", "shape": "box", "size": [0.04, 0.08, 0.05], "position": [0.40, 0.10],
         "rgba": WHITE},
        {"id": "can", "shape": "cylinder", "radius": 0.03, "height": 0.10,
         "position": [0.52, -0.14]},
        {"id": "block", "shape": "box", "size": [0.05, 0.06, 0.07], "position": [0.30, -0.15]},
    ],
}  # fmt: skip
#: The two spots the box goes between (x, y [m], its longer side's yaw [deg]), per world.
SPOTS = {
    "sim": ((0.36, 0.0, 90.0), (0.40, 0.10, 90.0)),
    "mock": ((0.40, 0.26, 90.0), (0.33, 0.18, 90.0)),
}
#: Placed: within this of the asked point [mm], tilted no more than the angle [deg]; its yaw
#: within the angle of the asked one is counted apart.
PLACED = (5.0, 3.0)
CAMERA_RATE = 3.0  # [Hz]
BOARD_ORIGIN = "0.22,0.45,0"


def rss_mb(pid: int) -> float:
    """Resident memory of a process [MB] (NaN once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except FileNotFoundError:
        pass
    return float("nan")


def children(pid: int) -> list[int]:
    """The process's direct children (the cell's camera process)."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.is_file() else []


def driver_stats(cfg: BusConfig, queries: int = 20) -> tuple[dict[str, int], float]:
    """The driver's counters, asked as an observer, and the p99 of ``queries`` round trips [ms]."""
    times, stats = [], None
    with open_session(cfg, listen=False) as s:
        for _ in range(queries):
            t0 = time.perf_counter()
            for reply in s.get(cfg.status_key(), timeout=2.0):
                if reply.ok is not None:
                    stats = json.loads(reply.ok.payload.to_bytes())["stats"]
            times.append((time.perf_counter() - t0) * 1000)
    if stats is None:
        raise RuntimeError(f"no status from the driver at {cfg.endpoint}")
    return stats, float(np.percentile(times, 99))


def _app(app: typer.Typer, args: list[str]) -> int:
    """Run a command line in this process; its exit code."""
    try:
        app(args, standalone_mode=False)
    except typer.Exit as done:
        return done.exit_code
    except SystemExit as done:
        return int(done.code or 0)
    return 0


def _yaw_deg(q: list[float]) -> float:
    w, x, y, z = q
    return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def judge(report: Path, spot: tuple[float, float, float], steps_before: int, hands: int) -> dict:
    """The world's word on a cycle: the box at ``spot``, upright, and the robot's touches.

    ``hands`` hand commands came before this cycle: the box's and the wrist's yaw [deg] at
    each of this cycle's (open, pre-grasp, close, release) say where it turned.
    """
    truth = json.loads(report.read_text())
    log = truth["hand_commands"][hands:]
    yaws = [
        (
            round(_yaw_deg(h["target"][3:]), 2),
            round(math.degrees(math.atan2(h["wrist_cam"][1][0], h["wrist_cam"][0][0])), 2),
        )
        for h in log
        if h["target"] is not None
    ]
    target = truth["objects"]["target"]
    now, standing = target["now"], target["start"][2]  # it started on the table top
    off = math.hypot(now[0] - spot[0], now[1] - spot[1]) * 1000
    on_table = abs(now[2] - standing) * 1000 <= PLACED[0]
    longer = 90.0 if target["extents"][0] < target["extents"][1] else 0.0
    turn = abs(math.remainder(_yaw_deg(now[3:]) + longer - spot[2], 180.0))  # every half turn
    w, x, y, _ = now[3:]
    tilt = math.degrees(2 * math.asin(min(1.0, math.hypot(x, y))))
    steps = truth["collisions"]["steps"]
    return {
        "placed": on_table and off <= PLACED[0] and tilt <= PLACED[1],
        "turned_within": turn <= PLACED[1],
        "place_error_mm": off,
        "place_error_deg": turn,
        "tilt_deg": tilt,
        "collision": steps > steps_before,
        "collision_steps": steps,
        "pairs": truth["collisions"]["pairs"],
        "hand_commands": len(truth["hand_commands"]),
        "yaws_at_hand_commands": yaws,
        "heights_at_hand_commands_mm": [
            round((h["target"][2] - standing) * 1000, 2) for h in log if h["target"] is not None
        ],
    }


def ask_report(cell: subprocess.Popen, report: Path, timeout: float = 10.0) -> None:
    """Have the cell write its report now, and wait for it."""
    before = report.stat().st_mtime_ns if report.exists() else 0
    cell.send_signal(signal.SIGUSR1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if report.exists() and report.stat().st_mtime_ns != before:
            time.sleep(0.05)  # written by rename: whole once it is there
            return
        time.sleep(0.02)
    raise RuntimeError("the cell did not write its report")


def start_driver(world: str, endpoint: str, work: Path) -> subprocess.Popen:
    """The driver process (the cell with its camera, or the mock), once it listens."""
    if world == "sim":
        (work / "world.json").write_text(json.dumps(WORLD))
        args = ["cell.cli", "serve", "--world", str(work / "world.json"), "--camera",
                "--camera-rate", str(CAMERA_RATE),
                "--report", str(work / "truth.json")]  # fmt: skip
    else:
        args = ["drivers.cli", "serve"]
    proc = subprocess.Popen(
        [sys.executable, "-m", *args, "--endpoint", endpoint],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    if "listening" not in (proc.stdout.readline() if proc.stdout else ""):
        proc.kill()
        raise RuntimeError(f"{args[0]} serve did not start")
    return proc


def cycle(k: int, world: str, endpoint: str, work: Path, scene: Path, out: Path) -> dict:
    """One cycle: (capture,) pick and place; its row as the stack tells it."""
    spot = SPOTS[world][k % 2]
    row: dict = {"cycle": k + 1, "spot": spot, "capture_seconds": None}
    if world == "sim":
        t0 = time.monotonic()
        cap = out / "cap"
        code = _app(twin, ["capture", "--ros-camera", "/camera", "--ros-endpoint", endpoint,
                           "--calibration", str(work / "cal.json"), "--out", str(cap),
                           "--rerun", "off"])  # fmt: skip
        row["capture_seconds"] = time.monotonic() - t0
        if code != 0:
            return row | {"status": "capture-failed", "reason": f"twin capture exited {code}"}
        scene = cap / "scene.json"
    at = f"{spot[0]},{spot[1]},{spot[2]}"
    code = _app(control, ["pick", "--driver", world, "--connect", endpoint, "--scene",
                          str(scene), "--place", at, "--out", str(out / "pick"),
                          "--rerun", "off"])  # fmt: skip
    if not (out / "pick" / "pick.json").is_file():
        return row | {"status": "pick-refused", "reason": f"control pick exited {code}"}
    result = json.loads((out / "pick" / "pick.json").read_text())
    place = result.get("place") or {}
    robot = result["robot_seconds"] + (place.get("robot_seconds") or 0.0)
    wait = result["wall_seconds"] - result["robot_seconds"]
    if place.get("robot_seconds") is not None:
        wait += place["wall_seconds"] - place["robot_seconds"]
    ok = result["status"] == "grasped" and place.get("status") == "placed"
    home = {}
    if ok:  # the arm out of the camera's way for the next capture
        _app(control, ["home", "--driver", world, "--connect", endpoint, "--scene",
                       str(out / "pick" / "scene.json"), "--out", str(out / "home")])  # fmt: skip
        home = json.loads((out / "home" / "home.json").read_text())
        robot += home["robot_seconds"]
        wait += home["wall_seconds"] - home["robot_seconds"]
    return row | {
        "status": place.get("status") if result["status"] == "grasped" else result["status"],
        "reason": place.get("reason") if result["status"] == "grasped" else result["reason"],
        "home": home.get("status"),
        "stack_placed": ok,
        "robot_seconds": robot,
        "pick_seconds": result["robot_seconds"],
        "place_seconds": place.get("robot_seconds"),
        "home_seconds": home.get("robot_seconds"),
        "compute_wait_seconds": wait,
        "pick_wait_seconds": result["wall_seconds"] - result["robot_seconds"],
    }


def block_row(rows: list[dict], diff: dict, rtt: float, rss: dict) -> dict:
    """The per-10-cycle row."""
    timed = [r for r in rows if r.get("robot_seconds") is not None]

    def median(key: str) -> float | None:
        values = [r[key] for r in rows if r.get(key) is not None]
        return float(np.median(values)) if values else None

    return {
        "cycles": rows[-1]["cycle"],
        "placed": sum(bool(r.get("placed")) for r in rows),
        "placed_within_3deg": sum(bool(r.get("placed") and r.get("turned_within")) for r in rows),
        "collisions": sum(bool(r.get("collision")) for r in rows),
        "robot_seconds_median": float(np.median([r["robot_seconds"] for r in timed]))
        if timed
        else None,
        "compute_wait_median": median("compute_wait_seconds"),
        "pick_wait_median": median("pick_wait_seconds"),
        "capture_seconds_median": median("capture_seconds"),
        "watchdog_holds": diff.get("held: no command", 0),
        "gone_holds": diff.get("held: controller gone", 0),
        "lost_commands": sum(diff.get(key, 0) for key in DROPS),
        "stale": diff.get("stale", 0),
        "duplicate": diff.get("duplicate", 0),
        "dropped_by_reason": {key: diff[key] for key in DROPS if diff.get(key)},
        "bus_rtt_p99_ms": rtt,
        **{f"{name}_rss_mb": mb for name, mb in rss.items()},
    }


def table(result: dict) -> str:
    """The printed table of a result."""
    head = (f"{'cycles':>7}{'placed':>8}{'<=3deg':>8}{'collis.':>8}{'robot s':>9}{'wait s':>8}"
            f"{'capture s':>10}{'wd holds':>9}{'lost':>6}{'rtt p99':>9}")  # fmt: skip
    names = [k.removesuffix("_rss_mb") for k in result["rows"][0] if k.endswith("_rss_mb")]
    lines = [head + "".join(f"{n + ' MB':>14}" for n in names)]

    def num(v: float | None, w: int, d: int = 2) -> str:
        return f"{v:>{w}.{d}f}" if v is not None else f"{'-':>{w}}"

    for r in result["rows"]:
        lines.append(
            f"{r['cycles']:>7}{r['placed']:>8}{r['placed_within_3deg']:>8}{r['collisions']:>8}"
            f"{num(r['robot_seconds_median'], 9)}{num(r['compute_wait_median'], 8)}"
            f"{num(r['capture_seconds_median'], 10)}{r['watchdog_holds']:>9}"
            f"{r['lost_commands']:>6}{num(r['bus_rtt_p99_ms'], 9)}"
            + "".join(num(r[f"{n}_rss_mb"], 14, 1) for n in names)
        )
    s = result["summary"]
    growth = ", ".join(f"{n} {g:+.1f} %" for n, g in s["rss_growth_pct"].items())
    lines.append(
        f"total: {s['placed']}/{s['cycles']} placed ({s['placed_within_3deg']} within 3 deg), "
        f"yaw error median {s['place_error_deg_median'] or 0:.1f} deg, "
        f"{s['collisions']} collisions, "
        f"{s['watchdog_holds']} watchdog holds, {s['lost_commands']} lost commands, "
        f"robot {s['robot_seconds_median']:.2f} s, wait {s['compute_wait_median']:.2f} s "
        f"(pick {s['pick_wait_median']:.2f} s) median; RSS growth from cycle 10: {growth}"
    )
    return "\n".join(lines)


def plot(result: dict, path: Path) -> None:
    """The per-10-cycle curve: placed, the arm's compute wait, each process's RSS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    x = [r["cycles"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2), constrained_layout=True)
    axes[0].plot(x, [r["placed"] for r in rows], "o-", label="placed (5 mm, upright)")
    axes[0].plot(x, [r["placed_within_3deg"] for r in rows], "s--", label="... and within 3 deg")
    axes[0].plot(x, [r["collisions"] for r in rows], "x:", label="collisions")
    axes[0].set(title="per 10 cycles", xlabel="cycle", ylim=(-0.5, 10.5))
    axes[0].legend(fontsize=7)
    axes[1].plot(x, [r["compute_wait_median"] for r in rows], "o-", label="compute wait")
    axes[1].plot(x, [r["pick_wait_median"] for r in rows], "s--", label="of the pick")
    axes[1].set(title="median wait per cycle [s]", xlabel="cycle")
    axes[1].legend(fontsize=7)
    for name in [k.removesuffix("_rss_mb") for k in rows[0] if k.endswith("_rss_mb")]:
        axes[2].plot(x, [r[f"{name}_rss_mb"] for r in rows], "o-", label=name)
    axes[2].set(title="RSS [MB]", xlabel="cycle")
    axes[2].legend(fontsize=7)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, path)


def summary(cycles: list[dict], rows: list[dict], rss: dict[str, list[float]]) -> dict:
    """What the soak says as a whole."""

    def growth(series: list[float]) -> float:
        return 100.0 * (series[-1] / series[0] - 1.0) if len(series) > 1 else 0.0

    def median(key: str) -> float | None:
        values = [c[key] for c in cycles if c.get(key) is not None]
        return float(np.median(values)) if values else None

    return {
        "cycles": len(cycles),
        "placed": sum(bool(c.get("placed")) for c in cycles),
        "placed_within_3deg": sum(bool(c.get("placed") and c.get("turned_within")) for c in cycles),
        "collisions": sum(bool(c.get("collision")) for c in cycles),
        "place_error_deg_median": median("place_error_deg"),
        "place_error_deg_max": max(
            (c["place_error_deg"] for c in cycles if "place_error_deg" in c), default=None
        ),
        "watchdog_holds": sum(r["watchdog_holds"] for r in rows),
        "lost_commands": sum(r["lost_commands"] for r in rows),
        "rss_growth_pct": {name: growth(series) for name, series in rss.items()},
        "robot_seconds_median": median("robot_seconds"),
        "pick_place_seconds_median": float(
            np.median([c["pick_seconds"] + c["place_seconds"] for c in cycles if c.get("placed")])
        )
        if any(c.get("placed") for c in cycles)
        else None,
        "compute_wait_median": median("compute_wait_seconds"),
        "pick_wait_median": median("pick_wait_seconds"),
        "capture_seconds_median": median("capture_seconds"),
        "place_error_mm_median": median("place_error_mm"),
        "failures": [f"cycle {c['cycle']}: {c.get('status')}: {c.get('reason')}"
                     for c in cycles if not c.get("placed")],
    }  # fmt: skip


def main() -> None:
    """Run the soak; print the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--world", choices=("sim", "mock"), default="sim")
    ap.add_argument("--json", type=Path, default=ROOT / "bench/results/soak.json")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs/soak.png")
    args = ap.parse_args()
    endpoint = free_loopback_endpoint()
    cfg = BusConfig(endpoint=endpoint)
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        work = Path(tmp)
        proc = start_driver(args.world, endpoint, work)
        cycles, rows, block = [], [], []
        rss: dict[str, list[float]] = {"driver": [], "controller": []}
        try:
            if args.world == "sim":
                rss["camera"] = []
                code = _app(twin, ["calibrate", "--ros-camera", "/camera", "--ros-endpoint",
                                   endpoint, "--board-origin", BOARD_ORIGIN,
                                   "--out", str(work / "cal.json")])  # fmt: skip
                if code != 0:
                    raise RuntimeError(f"twin calibrate exited {code}")
            scene = EXAMPLE_SCENE
            before, _ = driver_stats(cfg)
            steps = hands = 0
            for k in range(args.cycles):
                out = work / "cycle"
                shutil.rmtree(out, ignore_errors=True)  # nothing of the last cycle is read
                row = cycle(k, args.world, endpoint, work, scene, out)
                if args.world == "sim":
                    ask_report(proc, work / "truth.json")
                    row |= judge(work / "truth.json", row["spot"], steps, hands)
                    steps, hands = row["collision_steps"], row["hand_commands"]
                else:
                    row["placed"] = row.get("stack_placed", False)
                if (out / "pick" / "scene.json").is_file():  # the next cycle's belief (mock)
                    scene = work / "scene.json"
                    os.replace(out / "pick" / "scene.json", scene)
                cycles.append(row)
                block.append(row)
                print(
                    f"cycle {k + 1}: {row.get('status')}, placed {row.get('placed')}, "
                    f"robot {row.get('robot_seconds') or 0:.1f} s", flush=True,
                )  # fmt: skip
                if len(block) == 10 or k == args.cycles - 1:
                    after, rtt = driver_stats(cfg)
                    diff = {key: after.get(key, 0) - before.get(key, 0) for key in after}
                    now = {"driver": rss_mb(proc.pid), "controller": rss_mb(os.getpid())}
                    if args.world == "sim":
                        now["camera"] = sum(rss_mb(c) for c in children(proc.pid))
                    for name, mb in now.items():
                        rss[name].append(mb)
                    rows.append(block_row(block, diff, rtt, now))
                    before, block = after, []
                    partial = {"summary": summary(cycles, rows, rss), "rows": rows}
                    write_json(args.json, partial | {"world": args.world, "cycles": cycles})
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
    result = write_json(
        args.json,
        {"summary": summary(cycles, rows, rss), "rows": rows, "world": args.world,
         "cycles": cycles},
    )  # fmt: skip
    plot(result, args.plot)
    print(table(result))


if __name__ == "__main__":
    main()
