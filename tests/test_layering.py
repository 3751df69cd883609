"""The import rule of DESIGN.md §2, enforced by parsing every module's imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("perception", "twin", "control", "drivers")
ALLOWED = {
    "perception": set(),
    "drivers": set(),
    "twin": {"perception"},
    "control": {"twin", "perception", "drivers"},
}


def imported_packages(path: Path) -> set[str]:
    """Top-level project packages a module imports (absolute imports only)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found & set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_what_design_allows(package: str) -> None:
    """No module of a package imports a package DESIGN.md §2 forbids it."""
    bad = {}
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package} has no modules"
    for f in files:
        forbidden = imported_packages(f) - ALLOWED[package] - {package}
        if forbidden:
            bad[str(f.relative_to(ROOT))] = sorted(forbidden)
    assert not bad, f"forbidden imports: {bad}"


def test_checker_catches_a_forbidden_import(tmp_path: Path) -> None:
    """The parser sees both import forms, so the rule cannot pass vacuously."""
    f = tmp_path / "m.py"
    f.write_text("import twin.world\nfrom control.cli import app\nfrom . import sibling\n")
    assert imported_packages(f) == {"twin", "control"}


def test_the_product_refers_to_nothing_outside_the_repository() -> None:
    """A clone has no ../shared: no product file (code, model, docs, config) may point there."""
    outside = ("../shared", "DESIGN.md", "STYLE.md", "hiro.md", "real_cell.md", "apis.md")
    product = [
        p
        for p in ROOT.rglob("*")
        if p.is_file()
        and p.suffix in {".py", ".md", ".xml", ".json5", ".toml", ".sh", ""}
        and not {".venv", ".git", "tests", "bench", "runs", "twinservo.egg-info"}
        & set(p.relative_to(ROOT).parts)
    ]
    found = [
        f"{p.relative_to(ROOT)}: {word}"
        for p in product
        for word in outside
        if word in p.read_text(errors="ignore")
    ]
    assert len(product) > 50
    assert found == []
