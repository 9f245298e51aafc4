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


HEAVY = (
    "numba",
    "llvmlite",
    "gsplat",
    "onnxruntime",
    "open_clip",
    "pyrealsense2",
    "mcap",
    "mcap_ros2",
    "rerun",
    "rerun_bindings",
)
"""Kernel and model libraries (top-level names) that only a plugin's factory may import."""

LIST_PLUGINS = f"""
import contextlib, io, json, sys

def heavy():
    return sorted(m for m in sys.modules
                  if m.split(".")[0] in {HEAVY!r} or m.endswith("._cpu_kernels"))

from gsg_core.registry import default_registry
default_registry()
after_load = heavy()
from gsg_core.cli.main import main
with contextlib.redirect_stdout(io.StringIO()) as out:
    rc = main(["plugins", "--json"])
rows = json.loads(out.getvalue())["plugins"]
print(json.dumps({{"rc": rc, "after_load": after_load, "after_list": heavy(),
                  "names": sorted(r["kind"] + ":" + r["name"] for r in rows)}}))
"""


def test_registry_and_gsg_plugins_import_no_kernel_or_model_library():
    import json
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-c", LIST_PLUGINS], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.splitlines()[-1])
    assert res["rc"] == 0
    assert {"renderer:cpu", "renderer:gsplat", "detector:yolo_world", "source:mcap",
            "viewer:rerun"} <= set(res["names"])  # fmt: skip
    assert res["after_load"] == [] and res["after_list"] == []
