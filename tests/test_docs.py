"""The benchmark page and the README's headline are what bench/results gives, never hand-edited."""

from __future__ import annotations

import subprocess
import sys

from .conftest import ROOT

sys.path.insert(0, str(ROOT))
from bench import report  # noqa: E402


def test_benchmark_page_and_headline_match_the_results() -> None:
    """`bench/report.py --check` finds docs/benchmarks.md and the README's headline current."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "report.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_headline_numbers_come_from_the_results(tmp_path, monkeypatch) -> None:
    """A changed result changes the headline: the table is computed, not copied."""
    evaluate = (report.RESULTS / "evaluate_learned.json").read_text()
    for name in ("evaluate_learned", "evaluate_oracle", "evaluate_ibvs", "pick"):
        (tmp_path / f"{name}.json").write_text((report.RESULTS / f"{name}.json").read_text())
    monkeypatch.setattr(report, "RESULTS", tmp_path)
    before = report.headline()
    (tmp_path / "evaluate_learned.json").write_text(
        evaluate.replace('"converged": 40,', '"converged": 39,', 1)
    )
    after = report.headline()
    assert "| 40/40 |" in before.splitlines()[2] and "| 39/40 |" in after.splitlines()[2]
    assert before.splitlines()[3:] == after.splitlines()[3:]
