"""Make plugin packages discoverable through importlib.metadata without installing them.

A ``<name>.dist-info`` folder with METADATA and entry_points.txt on sys.path is exactly what pip
leaves behind, so entry-point discovery runs the real code path.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # tomli: the same parser as a package; the test extra installs it on Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
THIRDPARTY = REPO / "tests" / "thirdparty_plugin"


def write_dist_info(
    site: Path, dist_name: str, entry_points: dict[str, str], version: str = "0.1.0"
) -> Path:
    """Create ``site/<dist>-<version>.dist-info`` declaring ``entry_points`` in group gsg."""
    d = site / f"{dist_name.replace('-', '_')}-{version}.dist-info"
    d.mkdir(parents=True, exist_ok=True)
    (d / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist_name}\nVersion: {version}\n")
    lines = ["[gsg]"] + [f"{k} = {v}" for k, v in entry_points.items()]
    (d / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return d


def thirdparty_site(site: Path) -> Path:
    """Declare the example third-party plugin (read from its own pyproject.toml) under ``site``."""
    meta = tomllib.loads((THIRDPARTY / "pyproject.toml").read_text())
    project = meta["project"]
    write_dist_info(site, project["name"], project["entry-points"]["gsg"], project["version"])
    return site


def env_with_paths(*paths: Path) -> dict[str, str]:
    env = dict(os.environ)
    extra = os.pathsep.join(str(p) for p in paths)
    env["PYTHONPATH"] = extra + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env
