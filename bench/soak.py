"""Picks back to back over the bus against `drivers serve` as its own process: does it hold up?

Usage: .venv/bin/python bench/soak.py [--picks 50] [--json bench/results/soak.json]

Starts ``drivers serve --driver mock`` on a free loopback port, then runs ``control pick
--driver mock --connect`` (the shipped networks, the example scene) again and again in this
process, each pick from where the last one left the arm. After every pick it asks the driver's
status (an observer's query) for its counters. Per 10 picks it reports: grasped, the watchdog's
"no command" holds (a normal pick has none: planning and prediction keep the arm commanded),
the "controller gone" holds (one per pick: the controller leaves), the commands the driver
dropped (stale, future, duplicate, out-of-order, sequence jump, rejected, malformed, not
holder), the median robot and wall time, and both processes' RSS. Targets: every pick grasped,
0 "no command" holds, 0 dropped commands, RSS of each process within 5 % from pick 10 on.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import typer  # noqa: E402

from bench.results_io import write_json  # noqa: E402
from control.cli import app  # noqa: E402
from control.embedded import free_loopback_endpoint  # noqa: E402
from drivers.bus import BusConfig, open_session  # noqa: E402
from twin.examples import EXAMPLE_SCENE  # noqa: E402

DROPS = (
    "malformed", "rejected", "duplicate", "out-of-order", "sequence-jump", "stale", "future",
    "not-holder", "hand-malformed", "hand-rejected", "hand-duplicate", "hand-out-of-order",
    "hand-sequence-jump", "hand-stale", "hand-future", "hand-not-holder",
)  # fmt: skip


def rss_mb(pid: int) -> float:
    """Resident memory of a process [MB]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def driver_stats(cfg: BusConfig) -> dict[str, int]:
    """The driver's counters, asked as an observer."""
    with open_session(cfg, listen=False) as s:
        for reply in s.get(cfg.status_key(), timeout=2.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())["stats"]
    raise RuntimeError(f"no status from the driver at {cfg.endpoint}")


def one_pick(endpoint: str, out: Path) -> dict:
    """One `control pick --connect`; its pick.json (status, robot and wall time)."""
    args = ["pick", "--driver", "mock", "--connect", endpoint, "--scene", str(EXAMPLE_SCENE)]
    try:
        app([*args, "--out", str(out), "--rerun", "off"], standalone_mode=False)
    except typer.Exit:
        pass  # a failed pick exits 1: its pick.json says why
    return json.loads((out / "pick.json").read_text())


def table(result: dict) -> str:
    """The printed table of a result."""
    head = f"{'picks':>7}{'grasped':>9}{'no-cmd holds':>14}{'gone holds':>12}{'dropped':>9}"
    lines = [head + f"{'robot s':>9}{'wall s':>8}{'driver MB':>11}{'control MB':>12}"]
    for r in result["rows"]:
        lines.append(
            f"{r['picks']:>7}{r['grasped']:>9}{r['watchdog_holds']:>14}{r['gone_holds']:>12}"
            f"{r['dropped']:>9}{r['robot_seconds_median']:>9.1f}{r['wall_seconds_median']:>8.1f}"
            f"{r['driver_rss_mb']:>11.1f}{r['controller_rss_mb']:>12.1f}"
        )
    s, growth = result["summary"], result["summary"]["rss_growth_pct"]
    lines.append(
        f"total: {s['grasped']}/{s['picks']} grasped, {s['watchdog_holds']} no-command holds, "
        f"{s['lost_commands']} dropped commands, RSS growth driver {growth['driver']:+.1f} %, "
        f"controller {growth['controller']:+.1f} %"
    )
    return "\n".join(lines)


def main() -> None:
    """Run the soak; print the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--picks", type=int, default=50)
    ap.add_argument("--json", type=Path, default=ROOT / "bench/results/soak.json")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "soak")
    args = ap.parse_args()
    endpoint = free_loopback_endpoint()
    cfg = BusConfig(endpoint=endpoint)
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.cli", "serve", "--endpoint", endpoint],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    rows, picks, rss = [], [], {"driver": [], "controller": []}
    try:
        assert "listening" in proc.stdout.readline()
        block: list[dict] = []
        before = driver_stats(cfg)
        for k in range(args.picks):
            pick = one_pick(endpoint, args.out / f"{k:03d}")
            block.append(pick)
            picks.append(pick)
            robot = pick["robot_seconds"]
            print(f"pick {k + 1}: {pick['status']}, robot {robot:.1f} s", flush=True)
            if len(block) == 10 or k == args.picks - 1:
                after = driver_stats(cfg)
                diff = {key: after.get(key, 0) - before.get(key, 0) for key in after}
                rss["driver"].append(rss_mb(proc.pid))
                rss["controller"].append(rss_mb(os.getpid()))
                rows.append({
                    "picks": k + 1,
                    "grasped": sum(p["status"] == "grasped" for p in block),
                    "watchdog_holds": diff.get("held: no command", 0),
                    "gone_holds": diff.get("held: controller gone", 0),
                    "dropped": sum(diff.get(key, 0) for key in DROPS),
                    "dropped_by_reason": {key: diff[key] for key in DROPS if diff.get(key)},
                    "robot_seconds_median": float(np.median([p["robot_seconds"] for p in block])),
                    "wall_seconds_median": float(np.median([p["wall_seconds"] for p in block])),
                    "driver_rss_mb": rss["driver"][-1],
                    "controller_rss_mb": rss["controller"][-1],
                })  # fmt: skip
                before, block = after, []
    finally:
        proc.terminate()
        proc.wait(10)

    def growth(series: list[float]) -> float:
        return 100.0 * (series[-1] / series[0] - 1.0) if len(series) > 1 else 0.0

    summary = {
        "picks": len(picks),
        "grasped": sum(p["status"] == "grasped" for p in picks),
        "watchdog_holds": sum(r["watchdog_holds"] for r in rows),
        "lost_commands": sum(r["dropped"] for r in rows),
        "rss_growth_pct": {name: growth(series) for name, series in rss.items()},
        "failures": [f"pick {i + 1}: {p['reason']}" for i, p in enumerate(picks)
                     if p["status"] != "grasped"],
    }  # fmt: skip
    result = write_json(args.json, {"summary": summary, "rows": rows})
    print(table(result))


if __name__ == "__main__":
    main()
