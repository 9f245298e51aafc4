"""Collect ``PLUGIN_SPECS`` from every module of a built-in plugin package.

Each module of ``gsg_plugins.<package>`` that defines a module-level ``PLUGIN_SPECS`` list
contributes its specs. Modules must import cheaply: heavy libraries (onnxruntime, open_clip,
pyrealsense2, gsplat, numba) are imported inside factories; ``available()`` probes check that a
library is installed without importing it (tests/test_boundaries.py checks this).
"""

from __future__ import annotations

import importlib
import pkgutil

from gsg_core.registry import PluginSpec


def collect(package: str, kind: str) -> list[PluginSpec]:
    pkg = importlib.import_module(package)
    specs: list[PluginSpec] = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{package}.{info.name}")
        specs.extend(s for s in getattr(mod, "PLUGIN_SPECS", []) if s.kind == kind)
    return specs
