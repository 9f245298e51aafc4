"""gsg eval changes: a map's change events against a scene's true changes."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, emit_json

HELP = "change-detection success (disappear / relocate / appear) and false events against ground truth"
DESCRIPTION = """Score the change events of MAP (its changes.jsonl, written by gsg update or by
gsg run with update.detect_changes) against the true changes GT: a gt/changes.json file, or the
scene folder holding it (gsg synth --changed-out writes one). A true change is detected by an
event of its type and label within --max-distance metres of where it happened: 'disappeared'
near where it was, 'appeared' near where it is, 'moved' near both. A relocation counts only as a
'moved' event (the map's merge of a disappearance and an appearance of one label); one left as a
separate 'disappeared' + 'appeared' of its label is counted as split, not as false. gsg bench
dynamic scores each scene with the same rule.

Example:
  gsg eval changes out/room2 data/room_after --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder with changes.jsonl")
    p.add_argument("gt", help="gt/changes.json, or the scene folder that holds it")
    p.add_argument("--max-distance", type=float, default=0.4, metavar="M",
                   help="an event matches a change within this distance (metres, default 0.4)")  # fmt: skip
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    import math
    from pathlib import Path

    from gsg_core.dynamic.changes import CHANGES_FILE
    from gsg_core.errors import ConfigError
    from gsg_core.evaluation.changes import changes_path, match_changes, read_map_events
    from gsg_core.io.replica import read_changes_json

    if not (math.isfinite(args.max_distance) and args.max_distance > 0):
        raise ConfigError(f"--max-distance must be > 0, got {args.max_distance}")
    events = read_map_events(Path(args.map) / CHANGES_FILE)
    gt = changes_path(args.gt)
    res = match_changes(events, read_changes_json(gt), args.max_distance).report()
    if args.json:
        emit_json({"map": str(args.map), "gt": str(gt), "events": len(events), **res})
        return 0
    rate = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
    for t, n in res["changes"].items():
        print(f"{t}: {res['detected'][t]}/{n} detected ({rate(res['success_rate'][t])})")
    print(f"total: {sum(res['detected'].values())}/{res['changes_total']} "
          f"({rate(res['success_rate']['total'])}); {res['false_events']} false events, "
          f"{res['relocations_split']} relocations split into two events")  # fmt: skip
    for m in res["missed"]:
        print(f"missed: {m['type']} {m['label']} (object {m['object_id']})")
    for f in res["false"]:
        print(f"false: {f['type']} {f['label']} (map object {f['object_id']})")
    return 0
