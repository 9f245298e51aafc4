"""gsg eval traj: ATE and RPE of the poses a map's frames were mapped with."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, emit_json

HELP = "trajectory error (ATE with and without SE(3) alignment, RPE per frame) of a map"
DESCRIPTION = """Compare the poses a map's frames were mapped with (MAP/trajectory.txt) with the
true poses: those the map stores where its source had them (MAP/trajectory_gt.txt), or a TUM file
given with --gt (timestamp tx ty tz qx qy qz qw). Computed as evo computes them: timestamps
associated within --max-diff seconds, ATE as `evo_ape tum GT EST [-a]` (RMSE etc. of the position
errors, metres, with and without Umeyama SE(3) alignment), RPE as `evo_rpe tum GT EST --delta 1
--delta_unit f` (translation in metres, rotation in degrees). An updated map holds one visit per
recording; --visit picks one (default: the last, the map's current source).

Examples:
  gsg eval traj out/map --json
  gsg eval traj out/map --gt data/tum/rgbd_dataset_freiburg1_desk/groundtruth.txt
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", help="map folder")
    p.add_argument("--gt", metavar="FILE", help="true trajectory, TUM format (default: the "
                   "true poses stored in the map)")  # fmt: skip
    p.add_argument("--max-diff", type=float, default=0.01, metavar="S",
                   help="largest timestamp difference of an associated pair, seconds "
                   "(default 0.01, as evo)")  # fmt: skip
    p.add_argument("--visit", type=int, metavar="V", help="which visit of an updated map "
                   "(default: the last)")  # fmt: skip
    add_json_arg(p)


def _line(name: str, stats: dict | None, unit: str, digits: int, of: str) -> str:
    if stats is None:
        return f"{name}: n/a"
    return (f"{name}: RMSE {stats['rmse']:.{digits}f} {unit} (mean {stats['mean']:.{digits}f}, "
            f"median {stats['median']:.{digits}f}, max {stats['max']:.{digits}f}) over "
            f"{stats['n']} {of}")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from gsg_core.errors import ConfigError
    from gsg_core.evaluation.traj import evaluate_map_trajectory

    if not args.max_diff >= 0:
        raise ConfigError(f"--max-diff must be >= 0 seconds, got {args.max_diff}")
    res = evaluate_map_trajectory(args.map, args.gt, visit=args.visit, max_diff=args.max_diff)
    if args.json:
        emit_json(res)
        return 0
    n = res["poses"]
    print(f"{args.map} visit {res['visit']}: {n['matched']} of {n['estimated']} poses matched "
          f"to {n['true']} true poses ({res['gt']})")  # fmt: skip
    ate = res["ate_m"]
    print(_line("ATE, SE(3)-aligned", ate["aligned"], "m", 4, "poses"))
    if ate["aligned"] is None:
        print(f"  (not aligned: {res['alignment_note']})")
    print(_line("ATE, not aligned", ate["unaligned"], "m", 4, "poses"))
    rpe = res["rpe"]
    print(_line("RPE per frame, translation", rpe["translation_m"], "m", 4, "pairs"))
    print(_line("RPE per frame, rotation", rpe["rotation_deg"], "deg", 3, "pairs"))
    return 0
