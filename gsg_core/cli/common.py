"""Helpers shared by subcommands: JSON output and the config options every run-like command has."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", 1) == 0:
        return _jsonable(obj.item())
    return obj


def emit_json(obj: Any) -> None:
    """Print one JSON object on stdout (non-finite floats become null)."""
    sys.stdout.write(json.dumps(_jsonable(obj), indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()


def add_set_arg(p: argparse.ArgumentParser, help: str, dest: str = "overrides") -> None:
    """Repeated --set KEY=VALUE, collected into ``args.<dest>`` (a list)."""
    p.add_argument("--set", dest=dest, action="append", default=[], metavar="KEY=VALUE",
                   help=help)  # fmt: skip


def add_config_args(p: argparse.ArgumentParser) -> None:
    """-c/--config FILE and repeated --set section.key=value."""
    p.add_argument("-c", "--config", metavar="FILE.yaml", help="run config (YAML)")
    add_set_arg(p, "override a config value, e.g. --set source.type=replica (repeatable)")


def add_json_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
