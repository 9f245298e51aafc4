"""gsg batch: many scenes × config variants as jobs on Ray (or one by one), gathered into tables."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, emit_json

HELP = "run scenes × config variants as jobs on Ray (or --serial) and gather tables"
DESCRIPTION = """Run every scene × variant of a jobs file (YAML; format in docs/batch.md) as one
job in its own folder DIR/<scene>/<variant>/ (resolved config, maps, result.json), on Ray (a
local Ray on this machine, or the cluster at --address) or one by one in this process
(--serial). Finished jobs are skipped when the batch runs again; a failing job is reported with
its cause and does not stop the others. The results are gathered into DIR/results.md (one
table per step: rows scenes + mean, columns variant: metric), results.csv and results.json.
Exit code: 0 every job finished, 1 some failed, 2 a usage or config error (nothing ran).

Examples:
  gsg batch jobs.yaml --out runs/sweep
  gsg batch jobs.yaml --out runs/sweep --address 10.0.0.5:6379 --cpus-per-job 2
  gsg batch jobs.yaml --out runs/sweep --serial --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("jobs", metavar="JOBS.yaml", help="the jobs file")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="the batch folder: new, empty, or one gsg batch wrote (it continues)")  # fmt: skip
    p.add_argument("--address", metavar="ADDR", help="a running Ray cluster (ray start --head "
                   "prints it); default: start a local Ray on this machine")  # fmt: skip
    p.add_argument("--cpus-per-job", type=int, default=1, metavar="N",
                   help="CPUs Ray reserves for each job, and its torch threads (default 1)")  # fmt: skip
    p.add_argument("--serial", action="store_true",
                   help="run the jobs one by one in this process (no Ray)")  # fmt: skip
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.batch.jobs import build_jobs
    from gsg_core.batch.runner import run_batch

    jobs = build_jobs(args.jobs, args.out)
    report = run_batch(jobs, args.out, serial=args.serial, address=args.address,
                       cpus_per_job=args.cpus_per_job, show_progress=not args.json)  # fmt: skip
    counts = {s: report.count(s) for s in ("ok", "failed", "skipped")}
    files = [str(report.out / n) for n in ("results.md", "results.csv", "results.json")]
    if args.json:
        emit_json({"out": str(report.out), "counts": counts, "seconds": report.seconds,
                   "jobs": report.outcomes, "tables": report.results["tables"],
                   "files": files})  # fmt: skip
        return 0 if report.ok else 1
    ran = counts["ok"] + counts["failed"]
    print(f"{len(jobs)} jobs: {ran} ran ({counts['ok']} ok, {counts['failed']} failed) in "
          f"{report.seconds:.1f} s, {counts['skipped']} finished before (skipped)")  # fmt: skip
    for o in report.outcomes:
        if o["status"] == "failed":
            print(f"failed: {o['scene']}/{o['variant']}: {o['cause']}")
    print(f"tables: {files[0]} (and results.csv, results.json)")
    return 0 if report.ok else 1
