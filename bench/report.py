"""Render docs/benchmarks.md and the README's headline table from bench/results/*.json.

Usage: .venv/bin/python bench/report.py [--check]

Every table is printed by the benchmark's own ``table(result)`` from the JSON it wrote, so the
docs show exactly what a run printed, and the README's headline numbers come from the same
files. ``--check`` exits 1 when either file is not what the results give (the test suite runs
it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

RESULTS = ROOT / "bench" / "results"
DOC = ROOT / "docs" / "benchmarks.md"
README = ROOT / "README.md"
BEGIN, END = "<!-- headline: bench/report.py -->", "<!-- /headline -->"
POLICIES = ("learned", "oracle", "ibvs")
PAPER = {  # Table 1 and §7 of the paper
    "position_mm": 4.5,
    "orientation_deg": 1.6,
    "iterations": "~40",
    "ms_per_iteration": "1200 ms (GPU)",
    "pick": "20/20 (real robot)",
}


def load(name: str) -> dict | None:
    """``bench/results/<name>.json``, or None when that benchmark has not run."""
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def machine(result: dict) -> str:
    """The line naming what measured ``result``."""
    m = result.get("machine")
    if not m or "cpu" not in m:
        return "_Machine not recorded with this result._"
    threads = f", torch threads: {m['torch_threads']}" if m.get("torch_threads") else ""
    return f"_Measured on {m['cpu']}, {m['cores']} cores{threads}, {m['date'][:10]}._"


def _pick_row(pick: dict, policy: str, error_mm: float) -> dict | None:
    rows = [r for r in pick["rows"] if r["policy"] == policy and r["error_mm"] == error_mm]
    return rows[0] if rows else None


def headline() -> str:
    """The README's one results table: ours, the oracle, IBVS and the paper."""
    ev = {p: load(f"evaluate_{p}") for p in POLICIES}
    pick = load("pick")
    lines = [
        "| | ours (shipped networks) | oracle policy | IBVS baseline | paper |",
        "|---|---|---|---|---|",
    ]

    def row(label: str, cell: Callable[[str], str], paper: str) -> None:
        lines.append(f"| {label} | " + " | ".join(cell(p) for p in POLICIES) + f" | {paper} |")

    def servo(fmt: Callable[[dict], str]) -> Callable[[str], str]:
        return lambda p: fmt(ev[p]["summary"]) if ev[p] else "-"

    n = next((e["summary"]["sessions"] for e in ev.values() if e), 0)
    row(
        f"servo: converged ({n} sessions, 0-3 obstacles)",
        servo(lambda s: f"{s['converged']}/{s['sessions']}"),
        "-",
    )
    row(
        "servo: final error, position / orientation",
        servo(lambda s: f"{s['position_error_mm']:.2f} mm / {s['orientation_error_deg']:.2f}°"),
        f"{PAPER['position_mm']} mm / {PAPER['orientation_deg']}°",
    )
    row(
        "servo: iterations (median)",
        servo(lambda s: f"{s['iterations_median']:g}"),
        PAPER["iterations"],
    )
    row(
        "servo: compute per iteration (median)",
        servo(lambda s: f"{s['ms_per_iteration_median']:.1f} ms"),
        PAPER["ms_per_iteration"],
    )
    if pick is not None:
        errors = sorted({r["error_mm"] for r in pick["rows"]})

        def grasped(err: float) -> Callable[[str], str]:
            def cell(p: str) -> str:
                r = _pick_row(pick, p, err)
                return f"{r['grasped']}/{r['sessions']}" if r else "-"

            return cell

        for err in errors:
            r = next(r for r in pick["rows"] if r["error_mm"] == err)
            label = (
                "twin exact"
                if err == 0
                else f"at {err:g} mm / {r['error_deg']:g}° perception error"
            )
            row(
                f"pick from home, {label}: grasped",
                grasped(err),
                PAPER["pick"] if err == 0 else "-",
            )

        def worst(key: str) -> Callable[[str], str]:
            return lambda p: str(max(r[key] for r in pick["rows"] if r["policy"] == p))

        row("pick: collisions (approach, servo, lift)", worst("collisions"), "-")
        row(
            "pick: robot time (median)",
            lambda p: f"{_pick_row(pick, p, 0.0)['pick_seconds_median']:.1f} s",
            "-",
        )
    learned = ev["learned"]
    if learned is not None and learned.get("machine", {}).get("cpu"):
        m = learned["machine"]
        lines += ["", f"Compute measured on {m['cpu']} ({m['cores']} cores), {m['date'][:10]}."]
    return "\n".join(lines)


def _block(text: str) -> str:
    return f"```\n{text}\n```"


#: Each section: title, the result files it shows (in order), how to run it, what it measures.
SECTIONS = [
    (
        "The servo: the evaluation protocol (Table 1)",
        [f"evaluate_{p}" for p in POLICIES],
        "`.venv/bin/python bench/evaluate.py` (one policy: `control evaluate --sessions 40 "
        "--seed 0 --policy learned`)",
        "Random §6.2 targets with 0-3 obstacles 70-120 mm from them (§6.3), Range 1 starts, the "
        "mock driver's joint-level arm in process; the same 40 sessions for each policy. The "
        "oracle reads the true pose difference (the method's limit); IBVS servos on the red "
        "cross's corners and has no obstacle map. A cylinder's goal keeps the start's yaw (any "
        "closing direction fits it), so its ψ measures drift, not a turn to find. Compute per "
        "iteration is this machine's; the paper's is its GPU's. The arm here is the mock in "
        "process; over the bus (`--over-zenoh`) the driver interpolates each command over the "
        "servo period and the arm tracks it with a lag, so the next state finds the step "
        "unfinished and the servo takes a few more iterations.",
    ),
    (
        "The whole pick",
        ["pick"],
        "`.venv/bin/python bench/pick.py`",
        "`control evaluate --task pick` for each policy, with the physics world exact and with "
        "its objects off the twin's (moved horizontally, turned, their sizes off: the "
        "perception benchmark's worst fixture error rounded up). Every session starts at HIRO's "
        "home pose: approach, servo, preshape (where the fingers are not at the pre-grasp "
        "width yet), descend, close, lift, hold; the grasp is judged in the twin's physics. "
        "`pick s` is the median robot time of the whole pick at the 80 ms servo period; "
        "`compute s` the median wall time of the pick with the mock arm in process, which "
        "moves at once: the compute and planning a real arm stands still for.",
    ),
    (
        "The servo loop: time per iteration by stage",
        ["servo_learned", "servo_learned_paced", "servo_oracle", "servo_paper"],
        "`.venv/bin/python bench/servo.py --policy learned|oracle` (`--paced`: each period "
        "slept; `--preset paper`: 640x480 renders and paper-sized, untrained networks)",
        "10 sessions from seeded Range 1 starts on the target-only scene, telemetry saved. "
        "The mock arm runs in process and is paced as the robot is: over the bus the loop "
        "sleeps its period while the arm moves and the telemetry worker logs the tick, so here "
        "it waits for the worker there too (not counted). With `--paced` it sleeps the period "
        "as well, as the loop does over the bus, so each iteration starts as on the robot, "
        "after the CPU idled for the arm's 80 ms: that is the compute a run folder's "
        "`ticks.csv` shows on the robot. "
        "With no obstacle no step needs G, so CNN_avoid does not run here (the evaluation's "
        "0-3 obstacles time the steps where it does). The stages of one table are timed in "
        "the same run, so their shares hold on other machines; tables of different runs "
        "compare only roughly.",
    ),
    (
        "The networks: accuracy, inference, data-size curve",
        ["networks"],
        "`.venv/bin/python bench/networks.py [--curve MODEL ...]`",
        "CNN_approach on held-out pairs (new scenes, `twin dataset approach --set heldout`) by "
        "range; `fine 2x` is the fine network as the policy reads it (the mean of its Δx for "
        "(current, goal) and the inverse of its Δx for (goal, current)). CNN_avoid's MSE on "
        "held-out maps. Inference times take turns in one loop, so their ratios hold elsewhere. "
        "The curve servos each model of the data-size curve over 20 protocol sessions (that "
        "network alone), beside the paper's Table 2.",
    ),
    (
        "Inference runtimes",
        ["runtimes"],
        "`.venv/bin/python bench/runtimes.py` (OpenVINO after `pip install -e '.[runtimes]'`)",
        "The shipped fine CNN_approach and CNN_avoid exported through `torch.export` and "
        "optimised as the servo loads them, run by ONNX Runtime (the servo's runtime, "
        "control/runtime.py) and OpenVINO; `torch.export`'s own program run as a module and "
        "compiled ahead of time by AOTInductor (weights frozen in; it needs a C++ compiler); "
        "beside them TorchScript's trace-and-freeze (what the servo ran before; deprecated in "
        "the pinned torch) and eager PyTorch: one thread each, the same inputs, taking turns in "
        "one loop, each output compared with eager's. Each step is one call, as the servo makes "
        "it: the current image and the goal's features in, Δx out (CNN_approach's tower and "
        "comparison in one graph; TorchScript traced from the same methods). OpenVINO's default "
        "precision on a CPU with bfloat16 units is not float32, which its error column shows; "
        "ONNX Runtime is the fastest runtime equal to eager to 1e-5. ONNX Runtime and OpenVINO "
        "run the graph the servo loads, whose convolutions take a multiple of 16 input channels "
        "(zero channels added; ONNX Runtime's blocked layout needs it).",
    ),
    (
        "The QP: piqp against cvxopt",
        ["qp"],
        "`.venv/bin/python bench/qp.py`",
        "The same servo QPs, posed as the filter poses them (each joint's step in units of its "
        "box, the cost and the view rows normalised), solved by the servo's filter on piqp at "
        "its default tolerances and by cvxopt (the paper's solver) at 1e-11, in blocks of 50 "
        "taking turns in one run; the breakdown times piqp's update and solve of the box "
        "alone (the filter's first solve), how often the view rows are needed (its second), "
        "and the formulations the filter does not use.",
    ),
    (
        "Wrist-camera render",
        ["render"],
        "`.venv/bin/python bench/render.py`",
        "Median of 200 frames at each preset size with the arm moving (MuJoCo on EGL, Mesa).",
    ),
    (
        "Perception",
        ["perception"],
        "`.venv/bin/python bench/perception.py`",
        "Time per stage and accuracy on every RGBD fixture; when the public real frames are "
        "beside the repository (skipped otherwise), the 6-DOF GraspNet frames (IoU with the "
        "object's points) and OSD clutter frames (no ground truth: the count of fits).",
    ),
    (
        "The bus",
        ["bus"],
        "`.venv/bin/python bench/bus.py`",
        "Command → state round trips between two processes on loopback, and the mock driver's "
        "100 Hz loop.",
    ),
    (
        "Pick-and-place cycles back to back in the simulated cell",
        ["soak"],
        "`.venv/bin/python bench/soak.py --cycles 200`",
        "`cell serve --camera` of a scripted table (a white 40x80x50 mm box, a can, a grey box "
        "and a ChArUco board) is the driver and the camera, its own process; the controller "
        "calibrates once from the board, then each cycle captures the table from the camera, "
        "picks the box, puts it at the other of two spots (`control pick --place`) and goes home "
        "(`control home`). The cell's world judges every cycle: placed is the box on the table "
        "within 5 mm of the asked point, upright; its yaw against the asked one is counted apart "
        "(within 3 deg). Per 10 cycles: the driver's watchdog holds and dropped commands, the "
        "median robot time of a cycle (pick, place and home), the compute the arm waited for, "
        "the capture's time, the bus round trip's p99 (status queries) and each process's RSS. "
        "![soak curve](soak.png)",
    ),
    (
        "The real cell: recordings, calibration, labelled real frames",
        ["cell"],
        "`.venv/bin/python bench/cell.py`",
        "Every RGBD fixture recorded through the RealSense SDK's software device and played "
        "back through the live-camera path, against the folder's scene; the board-on-the-table "
        "calibration on twin renders with blur and noise; and, when present beside the "
        "repository, perception scored by mask points on every labelled real frame: two public "
        "1280x720 robot-cell frames (M2T2) and five 640x480 single-object tables (6-DOF "
        "GraspNet's demo). An object counts once only when one fit holds 80 % of its points and "
        "at most 20 % of that fit's labelled points are another object's; the table lists "
        "merged, split and missed objects, envelopes, boxes around several objects, how many "
        "box- and cylinder-shaped objects got a fitted primitive, and those primitives' worst "
        "extent against the object's measured one (`stable`: the same number of fits on 7 "
        "runs; times are their medians). The "
        "eye-to-hand calibration with the robot is measured by its test "
        "(`tests/test_calibration.py`).",
    ),
    (
        "Real frames without a calibration: a twin and a pick",
        ["twins"],
        "`.venv/bin/python bench/twins.py`",
        "Every real frame beside the repository (the GraspNet demo tables, the OSD clutter, the "
        "M2T2 cell with its camera pose left out) written as a scene folder with no camera pose "
        "and run as a user would: `twin capture --rgbd DIR`, then `control pick --scene` on the "
        "twin it made (learned servo, embedded mock arm, the twin's physics judging the grasp). "
        "`why` is the one-line reason a step stopped.",
    ),
    (
        "The pick judged by the simulated cell",
        ["sim"],
        "`.venv/bin/python bench/sim.py` (= `control evaluate --task pick --world sim`)",
        "Each session a fresh random world of `cell serve --camera` (a white box or cylinder "
        "target; 0-4 other objects, 0-3 of them mugs, bottles, bowls or tapered cans, boxes "
        "touching or stacked; a ChArUco board; the camera's pose, the light and the table's "
        "colour drawn per world): `twin calibrate` and `twin capture` read the cell's camera on "
        "its ROS 2 topics, and `control pick --driver sim` picks over the bus, each its own "
        "process. The stack never reads the world; whether the target rose with the hand, where "
        "the camera truly was and where the hand was at the pre-grasp against the true target "
        "come from the cell's report. `stack says` is the pick's own status; `pre mm`/`pre deg` "
        "the world's pre-grasp error (calibration, perception and servo together).",
    ),
    (
        "Beyond one process: Ray and DDP",
        ["distributed"],
        "`.venv/bin/python bench/distributed.py`",
        "`twin dataset approach --set fine` by the process pool and by a local Ray instance at "
        "each worker count (the same bytes either way; Ray's start and shutdown included), and "
        "one epoch of CNN_approach in one process and in two ranks with the same global batch "
        "(rank 0 validates alone at the epoch's end).",
    ),
    (
        "The paper preset on a GPU",
        ["paper_cuda"],
        "`python bench/paper_training.py --device cuda` on a machine with a GPU",
        "The servo step at the paper preset with the networks on the GPU and on the CPU in the "
        "same run, the 640x480 pairs generated, and CNN_approach trained for a bounded time: "
        "one timed epoch, then the epochs that fit the budget, with the curve.",
    ),
]


def _table(name: str, result: dict) -> str:
    import importlib

    module = "evaluate" if name.startswith("evaluate_") else name.split("_")[0]
    module = "paper_training" if module == "paper" else module
    return importlib.import_module(f"bench.{module}").table(result)


def page() -> str:
    """The whole of docs/benchmarks.md."""
    out = [
        "# Benchmarks",
        "",
        "Generated by `bench/report.py` from `bench/results/*.json`: do not edit by hand; "
        "`make bench` runs every benchmark and regenerates this page and the README's "
        "headline table. Each benchmark prints the table shown and records the machine that ran "
        "it. Speed on a shared machine varies between runs, so a speed claim is a ratio measured "
        "in one run, with the absolute time beside it and the machine named.",
        "",
        "## Headline",
        "",
        headline(),
    ]
    for title, names, command, about in SECTIONS:
        out += ["", f"## {title}", "", f"{command}. {about}"]
        for name in names:
            result = load(name)
            if result is None:
                out += ["", f"_`bench/results/{name}.json` not present: run the command above._"]
                continue
            out += ["", _block(_table(name, result)), "", machine(result)]
    return "\n".join(out) + "\n"


def readme(text: str) -> str:
    """``text`` (the README) with its headline block regenerated."""
    start, end = text.index(BEGIN) + len(BEGIN), text.index(END)
    return text[:start] + "\n" + headline() + "\n" + text[end:]


def main() -> None:
    """Write the page and the README's headline, or check them."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if either is out of date")
    args = ap.parse_args()
    from perception.files import write_text

    wanted = {DOC: page(), README: readme(README.read_text())}
    stale = [p for p, text in wanted.items() if not p.is_file() or p.read_text() != text]
    if args.check:
        for p in stale:
            print(f"{p.relative_to(ROOT)}: out of date; run .venv/bin/python bench/report.py")
        sys.exit(1 if stale else 0)
    for p in stale:
        write_text(p, wanted[p])
        print(f"wrote {p.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
