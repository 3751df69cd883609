"""The mutation report against a hand-made mutmut result: its counts and each survivor's reason."""

from __future__ import annotations

import json
import sys

import pytest

from .conftest import ROOT

sys.path.insert(0, str(ROOT / "scripts"))
import mutation_report  # noqa: E402

SOURCE = """
def x_clip__mutmut_orig(v: float, top: float) -> float:
    if v > top:
        raise ValueError(f"{v} is over {top}")
    return min(v, top)


def x_clip__mutmut_1(v: float, top: float) -> float:
    if v >= top:
        raise ValueError(f"{v} is over {top}")
    return min(v, top)


def x_clip__mutmut_2(v: float, top: float) -> float:
    if v > top:
        raise ValueError(f"XX{v} is over {top}XX")
    return min(v, top)


def x_clip__mutmut_3(v: float, top: float) -> float:
    if v > top:
        raise ValueError(f"{v} is over {top}")
    return max(v, top)


class Box:
    def xǁBoxǁarea__mutmut_orig(self) -> float:
        return self.w * self.h

    def xǁBoxǁarea__mutmut_1(self) -> float:
        return self.w / self.h
"""


@pytest.fixture
def results(tmp_path, monkeypatch):
    """A mutants folder holding one module: 5 mutants, two killed, three survived."""
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "lim.py").write_text(SOURCE)
    codes = {
        "pkg.lim.x_clip__mutmut_1": 0,
        "pkg.lim.x_clip__mutmut_2": 0,
        "pkg.lim.x_clip__mutmut_3": 1,
        "pkg.lim.xǁBoxǁarea__mutmut_1": 33,
        "pkg.lim.x_other__mutmut_1": -11,
    }
    meta = tmp_path / "pkg" / "lim.py.meta"
    meta.write_text(json.dumps({"exit_code_by_key": codes}))
    reasons = tmp_path / "reasons.toml"
    reasons.write_text('[reasons]\n"pkg.lim.xǁBoxǁarea__mutmut_1" = "accepted: a test case"\n')
    monkeypatch.setattr(mutation_report, "MUTANTS", tmp_path)
    monkeypatch.setattr(mutation_report, "REASONS", reasons)
    return meta, codes


def test_the_table_counts_killed_and_survivors_and_each_survivor_says_why(results) -> None:
    """Two of five killed (40 %); a loosened comparison, a message, a named reason, no test."""
    text = mutation_report.report()
    assert "| `pkg/lim.py` | 5 | 2 | 3 | 40.0 % |" in text
    assert "| all | 5 | 2 | 3 | 40.0 % |" in text
    rows = {line.split("|")[2].strip(): line for line in text.splitlines() if "__mutmut_" in line}
    assert set(rows) == {"`x_clip__mutmut_1`", "`x_clip__mutmut_2`", "`xǁBoxǁarea__mutmut_1`"}
    assert "`if v > top:` → `if v >= top:`" in rows["`x_clip__mutmut_1`"]
    assert "boundary" in rows["`x_clip__mutmut_1`"]
    assert "cosmetic" in rows["`x_clip__mutmut_2`"]
    area = rows["`xǁBoxǁarea__mutmut_1`"]
    assert "`return self.w * self.h` → `return self.w / self.h`" in area
    assert "no test executes it: accepted: a test case" in area


def test_a_run_not_finished_is_refused(results) -> None:
    """A mutant not yet run: no report, one line naming the module."""
    meta, codes = results
    meta.write_text(json.dumps({"exit_code_by_key": {**codes, "pkg.lim.x_clip__mutmut_9": None}}))
    with pytest.raises(SystemExit, match=r"pkg/lim.py: 1 mutants not run yet"):
        mutation_report.report()
