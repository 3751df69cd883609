"""``control servo --driver mock`` end to end: exit codes and the run folder."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .conftest import driver_process, run_control


def test_servo_with_defaults_converges_and_writes_the_run(tmp_path: Path) -> None:
    """Exit 0, a progress line per iteration, and CSV joints equal to what was printed."""
    out = tmp_path / "run"
    proc = run_control("servo", "--driver", "mock", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "converged" in proc.stdout
    for name in (
        "config.json",
        "ticks.csv",
        "first.png",
        "goal.png",
        "final.png",
        "pose_error.png",
    ):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader((out / "ticks.csv").open()))
    assert len(rows) == proc.stdout.count("iter ")
    last = rows[-1]
    err = np.hypot.reduce([float(last[k]) for k in ("dx_mm", "dy_mm", "dz_mm")])
    assert err < 3.0  # the shipped networks (the default policy) settle near 1.3 mm
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["result"]["status"] == "converged" and cfg["servo"]["gain"] == 0.7
    assert cfg["policy"] == "learned" and cfg["model"].endswith("control/weights/cpu")
    # every command the driver took, in its own report: what it applied is what was sent
    reports = {int(r["sequence"]): r for r in csv.DictReader((out / "commands.csv").open())}
    assert cfg["commands"] == {
        "sent": len(rows),
        "reported": len(rows),
        "outcomes": {"applied": len(rows)},
    }
    for row in rows:
        report = reports[int(row["sequence"])]
        sent = [float(v) for k, v in row.items() if k.startswith("sent_")]
        applied = [float(v) for k, v in report.items() if k.startswith("applied_")]
        assert report["outcome"] == "applied" and len(sent) == 6 and applied == sent


def test_servo_refuses_what_is_not_there(tmp_path: Path) -> None:
    """Bad input: exit 2 and no run folder.

    A driver that is not embedded, a missing model or scene, --device cuda without a GPU: one
    line; a policy that does not exist: typer's choice error naming the option.
    """
    import torch

    cases = [
        ["--driver", "hiro"],
        ["--policy", "learned", "--model", str(tmp_path / "no_model")],
        ["--scene", str(tmp_path / "missing.json")],
    ]
    if not torch.cuda.is_available():
        cases.append(["--device", "cuda"])
    for args in cases:
        out = tmp_path / "run"
        proc = run_control("servo", *args, "--out", str(out))
        assert proc.returncode == 2, args
        assert len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith("error: ")
        assert not out.exists()
    proc = run_control("servo", "--policy", "magic", "--out", str(out))
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and not out.exists()
    assert last.startswith("Error: Invalid value for '--policy'") and "'learned', 'oracle'" in last


def test_servo_that_cannot_converge_exits_1_with_the_reason(tmp_path: Path) -> None:
    """A step limit too small to converge: exit 1, reason on stderr, run folder written."""
    out = tmp_path / "run"
    proc = run_control("servo", "--max-iterations", "3", "--out", str(out))
    assert proc.returncode == 1
    assert "not converged after 3 iterations" in proc.stderr
    assert (out / "ticks.csv").is_file()


def test_servo_against_a_separate_driver_process(tmp_path: Path) -> None:
    """`drivers serve` in one process, `control servo --connect` in another: converges."""
    from control.embedded import free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    with driver_process(endpoint) as driver:
        # The driver starts at home, outside Range 1: the oracle policy copes with that.
        proc = run_control(
            "servo", "--connect", endpoint, "--policy", "oracle", "--out", str(tmp_path / "run")
        )
        assert proc.returncode == 0, proc.stderr
        assert "converged" in proc.stdout
        driver.terminate()
        out, _ = driver.communicate(timeout=10)
    assert driver.returncode == 0 and "stopped:" in out


def test_a_bug_during_a_run_is_not_called_bad_input(tmp_path: Path, monkeypatch) -> None:
    """A ValueError from inside the loop (a shape mismatch) is a bug, not bad input: exit 1.

    Before, any ValueError during a run was reported as bad input with exit 2. An unknown
    --rerun mode still is bad input.
    """
    from typer.testing import CliRunner

    import control.servo
    from control.cli import app

    def broken(current, goal):
        raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

    monkeypatch.setattr(control.servo, "pose_error", broken)
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["servo", "--policy", "oracle", "--out", str(out)])
    assert result.exit_code == 1 and isinstance(result.exception, ValueError), result.output
    bad = CliRunner().invoke(app, ["servo", "--rerun", "sideways", "--out", str(out)])
    assert bad.exit_code == 2 and "--rerun 'sideways': use spawn" in bad.output
