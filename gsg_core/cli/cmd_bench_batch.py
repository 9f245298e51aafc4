"""gsg bench batch: N small batch jobs one by one vs as Ray tasks on this machine (gsg_core.bench.batch)."""

from __future__ import annotations

import argparse

from gsg_core.cli.common import add_json_arg, emit_json

HELP = "wall time of N small batch jobs: serial vs on a local Ray (speed-up, Ray's start-up)"
DESCRIPTION = """Run N small synthetic jobs (step run) one by one in this process, then as Ray tasks
on a local Ray with --cpus CPUs, and report the wall times, the speed-up, Ray's start-up cost
(ray.init, and the workers' first task) measured separately, and whether both runs gave the same
numbers (exit 1 when a job failed or they differ). Needs Ray (pip install 'gsg[batch]').

Example:
  gsg bench batch --jobs 6 --cpus 2 --json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jobs", type=int, default=6, help="number of jobs (default 6)")
    p.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray (default 2)")
    p.add_argument("--frames", type=int, default=5, help="frames per job (default 5)")
    p.add_argument("--width", type=int, default=128, help="image width, pixels (default 128)")
    p.add_argument("--height", type=int, default=96, help="image height, pixels (default 96)")
    p.add_argument("--final-iterations", type=int, default=10,
                   help="final refinement steps per job (default 10)")  # fmt: skip
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    from gsg_core.bench.batch import bench_batch
    from gsg_core.errors import ConfigError

    for name in ("jobs", "cpus", "frames"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name} must be >= 1, got {getattr(args, name)}")
    res = bench_batch(args.jobs, args.cpus, args.frames, args.width, args.height,
                      args.final_iterations)  # fmt: skip
    if not args.json:
        print(f"{res.jobs} jobs of {res.frames} frames at {res.width}x{res.height}: serial "
              f"{res.serial_s:.1f} s, on Ray ({res.cpus} CPUs) {res.ray_jobs_s:.1f} s: speed-up "
              f"{res.speedup:.2f}")  # fmt: skip
        print(f"Ray's start-up: ray.init {res.ray_init_s:.1f} s, first job on each worker "
              f"{res.ray_warmup_s:.1f} s; speed-up with start-up {res.speedup_with_startup:.2f}")
        print(f"serial with one thread per job {res.serial_1cpu_s:.1f} s: speed-up "
              f"{res.speedup_1cpu:.2f}")
        print(f"same numbers: {'yes' if res.numbers_equal else 'NO'}; failed jobs: {res.failed}")
    else:
        emit_json(res.to_dict())
    return 0 if res.failed == 0 and res.numbers_equal else 1
