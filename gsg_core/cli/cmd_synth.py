"""gsg synth: write built-in synthetic scenes (and a changed second visit) in the Replica layout."""

from __future__ import annotations

import argparse
import logging

import yaml

from gsg_core.cli.common import add_json_arg, add_set_arg, emit_json
from gsg_core.errors import ConfigError

HELP = (
    "write a built-in synthetic scene (and a changed copy) in the Replica layout with ground truth"
)
DESCRIPTION = """Render a procedural furnished room to DIR in the NICE-SLAM Replica layout:
results/frame*.jpg, results/depth*.png, traj.txt, cam_params.json, plus ground truth
(instances/inst*.png, instances/objects.json, gt/semantic_points.npz, queries.jsonl).
With --changed-out, the same room after scripted edits, seen along a new trajectory, goes to DIR2
with gt/changes.json. Any other option of the synthetic source is set with --set KEY=VALUE
(e.g. --set depth_noise=true --set pose_noise=true).

Example:
  gsg synth --preset medium --seed 3 --out data/syn3 --changed-out data/syn3b --disappear 2 --relocate 2 --appear 1
"""

log = logging.getLogger("gsg.synth")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset", default="medium", choices=["small", "medium", "large"], help="scene size"
    )
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder of the first visit: "
                   "a new or empty folder or one gsg synth wrote, which is replaced")  # fmt: skip
    p.add_argument(
        "--frames", type=int, default=None, help="frames per visit (default: the source's)"
    )
    p.add_argument("--width", type=int, default=None, help="image width, pixels")
    p.add_argument("--height", type=int, default=None, help="image height, pixels")
    p.add_argument(
        "--changed-out", metavar="DIR2", default=None, help="also write the edited room here"
    )
    p.add_argument("--disappear", type=int, default=0, help="small objects removed in DIR2")
    p.add_argument("--relocate", type=int, default=0, help="small objects moved in DIR2")
    p.add_argument("--appear", type=int, default=0, help="new small objects in DIR2")
    p.add_argument(
        "--move-assets", type=int, default=0, help="assets moved with their contents in DIR2"
    )
    p.add_argument(
        "--edit-seed", type=int, default=None, help="seed of the edits (default: seed + 1)"
    )
    add_set_arg(p, "any other synthetic source option (repeatable)", dest="options")
    add_json_arg(p)


def _options(args: argparse.Namespace) -> dict:
    opts: dict = {"preset": args.preset, "seed": args.seed}
    for k in ("frames", "width", "height", "edit_seed"):
        if getattr(args, k) is not None:
            opts[k] = getattr(args, k)
    for item in args.options:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        k, v = item.split("=", 1)
        opts[k.strip()] = yaml.safe_load(v) if v.strip() else ""
    return opts


def run(args: argparse.Namespace) -> int:
    from contextlib import ExitStack

    from gsg_core.io.outputs import check_output, output_lock
    from gsg_core.io.synth import synthesize

    edits = {
        "disappear": args.disappear,
        "relocate": args.relocate,
        "appear": args.appear,
        "move_assets": args.move_assets,
    }
    outs = [("--out", args.out, [])]
    if args.changed_out is not None:
        outs.append(("--changed-out", args.changed_out, [("the output --out", args.out)]))
    for flag, path, others in outs:
        check_output(path, flag=flag, kind="synth", sources=others)
    with ExitStack() as locks:
        for _, path, _ in outs:
            locks.enter_context(output_lock(path))
        res = synthesize(_options(args), args.out, args.changed_out, edits)
    seqs = [s for s in (res.before, res.after) if s is not None]
    rows = [
        {
            "path": str(s.path),
            "frames": s.frames,
            "objects": s.objects,
            "changes": s.changes,
            "queries": s.queries,
            "semantic_points": s.semantic_points,
        }
        for s in seqs
    ]
    if args.json:
        emit_json({"sequences": rows})
        return 0
    for r in rows:
        print(
            f"{r['path']}: {r['frames']} frames, {r['objects']} objects, {r['changes']} changes, "
            f"{r['queries']} queries, {r['semantic_points']} ground-truth points"
        )
    return 0
