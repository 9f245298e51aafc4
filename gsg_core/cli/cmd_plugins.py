"""gsg plugins: list every plugin with its kind, distribution and availability."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, emit_json
from gsg_core.registry import default_registry

HELP = "list installed plugins (kind, name, distribution, available or why not)"
DESCRIPTION = """List every plugin found through the 'gsg' entry-point group.

Example:
  gsg plugins --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    reg = default_registry()
    rows = []
    for ls in reg.all():
        avail = ls.spec.available()
        rows.append(
            {
                "kind": ls.spec.kind,
                "name": ls.spec.name,
                "distribution": ls.distribution,
                "entry_point": ls.entry_point,
                "available": avail.ok,
                "reason": avail.reason,
                "description": ls.spec.description,
            }
        )
    broken = [
        {"entry_point": b.entry_point, "distribution": b.distribution, "error": b.error}
        for b in reg.broken
    ]
    if args.json:
        emit_json({"plugins": rows, "broken": broken})
        return 0
    width = max((len(r["name"]) for r in rows), default=4)
    for r in rows:
        state = "yes" if r["available"] else f"no: {r['reason']}"
        print(
            f"{r['kind']:<10} {r['name']:<{width}}  [{r['distribution']}]  {r['description']}  "
            f"(available: {state})"
        )
    for b in broken:
        print(f"BROKEN     {b['entry_point']}  [{b['distribution']}]  {b['error']}")
    return 0
