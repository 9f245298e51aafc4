"""gsg sources inspect: what a run would see from its frame source."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_config_args, add_json_arg, emit_json
from gsg_core.io.frames import inspect_source, load_source

HELP = "show frame count, resolution, intrinsics, depth range and poses of a source"
DESCRIPTION = """Open the run config's frame source and report what a run would see: frame count,
resolution, intrinsics, depth scale, the depth range of a few frames, the first and last pose, the
pose source, timestamp gaps, frames that miss a colour or depth file, and skipped frames; for
recordings and cameras also how colour and depth were paired in time (tolerance, offsets, frames
left without a partner and why) and how depth was put into the colour camera. Only the source
section of the config is read. With source.on_error=raise (the default) a frame that misses a file
is an error that names it, as in a run; with skip it is listed here and left out. Every key of
--json is described in docs/sources.md ("What gsg sources inspect prints").

Example:
  gsg sources inspect --set source.type=replica --set source.path=data/room0 --json
  gsg sources inspect -c configs/sevenscenes.yaml
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_args(p)
    p.add_argument(
        "--sample",
        type=int,
        default=5,
        metavar="N",
        help="frames whose depth range is measured (default 5)",
    )
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    name, options, source = load_source(args.config, args.overrides)
    info = {"source": name, **inspect_source(source, sample=max(1, args.sample))}
    path = getattr(options, "path", None)
    if path is not None:
        info["path"] = str(path)
    if args.json:
        emit_json(info)
        return 0
    lists = {"depth", "skipped_examples", "missing_examples", "first_pose", "last_pose",
             "unpaired_examples", "incomplete_examples", "pair_dt", "depth_registration"}  # fmt: skip
    for key, value in info.items():
        if key not in lists:
            print(f"{key:>20}: {value}")
    for key in ("first_pose", "last_pose"):
        if info.get(key):
            print(f"{key:>20}: position {[round(v, 4) for v in info[key]['position']]}")
    for d in info["depth"]:
        rng = (
            f"{d.get('min', 0):.3f} .. {d.get('max', 0):.3f} m" if "min" in d else "no valid depth"
        )
        print(f"{'depth':>20}: frame {d['index']}: {rng}, {100 * d['valid_fraction']:.0f}% valid")
    if "pair_dt" in info:
        p = info["pair_dt"]
        spread = (f", |colour - depth| median {p['median']:.3f} s, max {p['max']:.3f} s"
                  if p["pairs"] else "")  # fmt: skip
        print(f"{'pairing':>20}: within {p['max_dt']:.3f} s: {p['pairs']} pair(s){spread}")
    for key in ("unpaired_examples", "incomplete_examples"):
        for e in info.get(key, []):
            near = (
                ""
                if e["nearest_dt"] is None
                else f", nearest other frame {e['nearest_dt']:.3f} s away"
            )
            print(f"{key.split('_')[0]:>20}: {e['stream']} at {e['time']:.3f} s{near}")
    reg = info.get("depth_registration")
    if reg:
        print(f"{'depth registration':>20}: {reg['mode']}: {reg['why']}")
    for m in info.get("missing_examples", []):
        print(f"{'missing':>20}: {m['frame']}: {m['file']}")
    for s in info.get("skipped_examples", []):
        print(f"{'skipped':>20}: {s['frame']}: {s['reason']}")
    return 0
