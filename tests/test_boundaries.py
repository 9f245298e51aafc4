"""Architecture boundaries that the code must keep (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_core_never_imports_plugins():
    offenders = [
        str(p.relative_to(REPO))
        for p in (REPO / "gsg_core").rglob("*.py")
        if any(
            m == "gsg_plugins"
            or m.startswith("gsg_plugins.")
            or m == "plugins"
            or m.startswith("plugins.")
            for m in _imports(p)
        )
    ]
    assert offenders == []


def test_plugins_never_import_other_plugin_packages():
    offenders = []
    for p in (REPO / "plugins").rglob("*.py"):
        pkg = p.relative_to(REPO / "plugins").parts[0]
        for m in _imports(p):
            if (
                m.startswith("gsg_plugins.")
                and m.split(".")[1] != pkg
                and m != "gsg_plugins._collect"
            ):
                offenders.append(f"{p.relative_to(REPO)} imports {m}")
    assert offenders == []


def test_nothing_imports_the_cli():
    offenders = [
        str(p.relative_to(REPO))
        for root in ("gsg_core", "plugins")
        for p in (REPO / root).rglob("*.py")
        if "cli" not in p.relative_to(REPO).parts
        and any(m.startswith("gsg_core.cli") for m in _imports(p))
    ]
    assert offenders == []
