"""The import rule (docs/architecture.md), enforced by parsing every module's imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("perception", "twin", "control", "drivers", "cell")
#: cell, the simulated world the stack is tested against, is imported by no product package:
#: the stack sees it only as a robot on the bus.
ALLOWED = {
    "perception": set(),
    "drivers": set(),
    "twin": {"perception"},
    "control": {"twin", "perception", "drivers"},
    "cell": {"drivers", "perception", "twin"},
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
    """No module of a package imports a package the import rule forbids it."""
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


def module_name(path: Path) -> str:
    """The dotted name of a module of ours (a package's ``__init__`` is the package)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_imports(path: Path) -> set[str]:
    """Our modules that a module imports, relative and deferred imports included."""
    package = path.relative_to(ROOT).parts[:-1]  # where its relative imports start
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package[: len(package) - node.level + 1]
                base = ".".join((*up, base) if base else up)
            found |= {base, *(f"{base}.{a.name}" for a in node.names)}
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle of ``graph`` (module -> modules it imports), or []."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str]:
        state[m], _ = 1, stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        state[m], _ = 2, stack.pop()
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []


def test_no_module_imports_in_a_circle() -> None:
    """Not even through an import deferred into a function (ibvs and policy once did)."""
    graph = {
        module_name(f): module_imports(f) for pkg in PACKAGES for f in (ROOT / pkg).rglob("*.py")
    }
    graph = {m: {n for n in deps if n in graph and n != m} for m, deps in graph.items()}
    assert len(graph) > 60
    assert _cycle(graph) == []
    assert _cycle({"control.a": {"control.b"}, "control.b": {"control.a"}}) == [
        "control.a",
        "control.b",
        "control.a",
    ]
