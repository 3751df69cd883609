"""Write docs/mutation.md from mutmut's results: the score per module and every survivor.

Run after ``mutmut run`` (``make mutate`` does both). Each surviving mutant is listed with the
line it changes and why it survives: a reason recognised from the change itself (a boundary
comparison, a message's text, a keyword whose default gives the same result), or the reason
given for it by name in docs/mutation-reasons.toml, or "not covered by a test".
"""

from __future__ import annotations

import difflib
import json
import re
import sys
import tomllib
from collections import Counter
from pathlib import Path

from perception.files import write_text

ROOT = Path(__file__).resolve().parent.parent
MUTANTS = ROOT / "mutants"
REASONS = ROOT / "docs" / "mutation-reasons.toml"
OUT = ROOT / "docs" / "mutation.md"

#: Exit codes of a mutant's test run that mean its tests failed (killed: a failure, a crash, or
#: -24, mutmut's CPU-time limit on a mutant that loops) or passed (survived).
KILLED = {1, 2, 3, -9, -11, -24}
SURVIVED = {0}
NO_TESTS = {33}

#: Reasons recognised from the change alone, tried in order: (pattern on the removed line,
#: pattern on the added line, reason). ``None`` matches any line.
RULES: list[tuple[str | None, str | None, str]] = [
    (
        r"f\"|\"[^\"]*\"|'",
        r"XX|\"[A-Z0-9 ,:()%.-]+\"|1001|/ 1000|None\)$|None,$",
        "cosmetic: the text of a message or label",
    ),
    (
        r"dtype=float|astype\(float\)",
        r"dtype=None|astype\(None\)|\(q, \)|, \)",
        "equivalent: the values are floats already",
    ),
    (r"balanced_tree|compact_nodes", None, "equivalent: the KD-tree's layout, not its pairs"),
    (r"directed=", None, "equivalent: the weak components of a symmetric graph"),
    (r"minlength=", None, "equivalent: the largest label is always present"),
    (r"strict=", None, "equivalent: the zipped sequences are of one length"),
    (r"indexing=", None, "equivalent: the same grid points in another order"),
    (r"initial=", None, "equivalent: only the empty case differs, and it loops over nothing"),
    (
        r"ICPConvergenceCriteria|segment_plane|ransac_n|num_iterations|random\.seed",
        None,
        "tolerance: a solver's stopping rule or sampling; the tests' fits end at the same pose",
    ),
    (r"verbose|preconditioner_iter", None, "equivalent: the solver's output or scaling"),
    (r"_ms\(|perf_counter", None, "cosmetic: a reported time"),
    (r'float\("nan"\)', None, "equivalent: the same NaN"),
]

_COMPARISON = re.compile(r"<=|>=|<|>")


def _boundary(old: str, new: str) -> bool:
    """Whether the change only turns a strict comparison into a loose one, or back."""
    swap = {"<": "<=", "<=": "<", ">": ">=", ">=": ">"}
    for m in _COMPARISON.finditer(old):
        op = m.group()
        if op in swap and old[: m.start()] + swap[op] + old[m.end() :] == new:
            return True
    return False


def _functions(text: str) -> dict[str, str]:
    """The source of every ``def x...__mutmut_*`` block of a mutmut-instrumented file.

    A block ends at the next line indented no deeper than its ``def`` (a decorator, the next
    function or method, the class's end).
    """
    blocks: dict[str, str] = {}
    name, indent, lines = None, 0, []
    for line in text.splitlines():
        depth = len(line) - len(line.lstrip())
        m = re.match(r"( *)def (x\S*?__mutmut_(?:orig|\d+))\(", line)
        ends = name and line.strip() and depth <= indent and not line.lstrip().startswith(")")
        if m or ends:
            if name:
                blocks[name] = "\n".join(lines)
            name, lines = None, []
        if m:
            name, indent, lines = m.group(2), len(m.group(1)), [line]
        elif name:
            lines.append(line)
    if name:
        blocks[name] = "\n".join(lines)
    return blocks


def _change(blocks: dict[str, str], key: str) -> tuple[str, str]:
    """The (removed, added) lines of a mutant against its original function."""
    local = key.rsplit(".", 1)[-1]
    orig = blocks.get(re.sub(r"__mutmut_\d+$", "__mutmut_orig", local), "")
    body = blocks.get(local, "")
    old, new = [], []
    strip = re.compile(r"__mutmut_(?:orig|\d+)")
    for d in difflib.ndiff(strip.sub("", orig).splitlines(), strip.sub("", body).splitlines()):
        if d.startswith("- "):
            old.append(d[2:].strip())
        elif d.startswith("+ "):
            new.append(d[2:].strip())
    return " ".join(old), " ".join(new)


def _reason(key: str, old: str, new: str, given: dict[str, str]) -> str:
    """Why a survivor survives: the reason given for it by name, else one its change shows."""
    if key in given:
        return given[key]
    if _boundary(old, new):
        return "boundary: the two differ only where the compared values are equal"
    for before, after, reason in RULES:
        if (before is None or re.search(before, old)) and (after is None or re.search(after, new)):
            return reason
    return "not covered: no test tells it from the code"


def _kind(why: str) -> str:
    """The reason's kind: its first words up to a colon, "equivalent on ..." as equivalent."""
    head = why.split(":")[0]
    return (
        "not covered"
        if head.startswith("not covered")
        else head.split(" on ")[0].split(" unless")[0]
    )


def report() -> str:
    """The markdown of docs/mutation.md."""
    given = tomllib.loads(REASONS.read_text())["reasons"] if REASONS.exists() else {}
    rows, listed = [], []
    for meta in sorted(MUTANTS.rglob("*.py.meta")):
        source = meta.with_suffix("")
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        module = str(source.relative_to(MUTANTS))
        pending = [k for k, v in codes.items() if v is None]
        if pending:
            sys.exit(f"error: {module}: {len(pending)} mutants not run yet (mutmut run first)")
        killed = sum(v in KILLED for v in codes.values())
        survivors = sorted(k for k, v in codes.items() if v in SURVIVED | NO_TESTS)
        rows.append((module, len(codes), killed, len(survivors)))
        blocks = _functions(source.read_text())
        for key in survivors:
            old, new = _change(blocks, key)
            why = _reason(key, old, new, given)
            if codes[key] in NO_TESTS:
                why = "no test executes it: " + why
            listed.append((module, key.rsplit(".", 1)[-1], old, new, why))
    out = [
        "# Mutation testing",
        "",
        "Generated by `scripts/mutation_report.py` from `make mutate` (mutmut 3; the modules",
        "and tests are listed under `[tool.mutmut]` in `pyproject.toml`). A mutant is killed",
        "when a test fails on it.",
        "",
        "| module | mutants | killed | survived | score |",
        "|---|---|---|---|---|",
    ]
    for module, n, killed, survived in rows:
        out.append(f"| `{module}` | {n} | {killed} | {survived} | {100 * killed / n:.1f} % |")
    n, k = sum(row[1] for row in rows), sum(row[2] for row in rows)
    out += [f"| all | {n} | {k} | {n - k} | {100 * k / n:.1f} % |", ""]
    kinds = Counter(_kind(why) for *_, why in listed)
    out += [
        "Survivors by reason: " + ", ".join(f"{w} {c}" for w, c in kinds.most_common()) + ".",
        "",
    ]
    out += [
        "## Every survivor",
        "",
        "| module | mutant | change | why it survives |",
        "|---|---|---|---|",
    ]
    for module, name, old, new, why in listed:
        change = f"`{old}` → `{new}`".replace("|", "\\|") if old or new else ""
        out.append(f"| `{module}` | `{name}` | {change} | {why} |")
    return "\n".join(out) + "\n"


def main() -> None:
    """Write the report and print its table."""
    text = report()
    write_text(OUT, text)  # atomically: a report is whole or the old one stays
    print(text.split("\n## Every survivor")[0])


if __name__ == "__main__":
    main()
