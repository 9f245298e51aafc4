"""``gsg bench batch``: wall time of N small batch jobs one by one in this process and as Ray
tasks on a local Ray of this machine.

The jobs: N small synthetic scenes (preset small, seeds 0..N-1, ``frames`` frames of
``width`` x ``height``, ``final_iterations`` final steps), step ``run``, one variant. Measured,
one after the other:

- ``serial_s``: the N jobs with ``--serial``, each with the whole machine (``cpus`` torch and
  numba threads), after one untimed warm-up job in this process (``serial_warmup_s``: torch
  imported, numba's kernels compiled or loaded from its cache), as in a long batch;
- ``serial_1cpu_s``: the same with one thread per job (what each Ray task gets);
- ``ray_init_s``: ``ray.init`` of a local Ray with ``cpus`` CPUs;
- ``ray_warmup_s``: one job on each of the ``cpus`` workers at once (the worker processes start,
  import gsg and load numba's kernels; with the job itself);
- ``ray_jobs_s``: the N jobs as Ray tasks of one CPU each on those warm workers.

``speedup`` is ``serial_s / ray_jobs_s``; ``speedup_with_startup`` puts Ray's start-up
(``ray_init_s + ray_warmup_s``) on the Ray side; ``speedup_1cpu`` is
``serial_1cpu_s / ray_jobs_s`` (the same threads per job on both sides: at most ``cpus``). ``numbers_equal``: both runs' tables hold the
same numbers (wall times aside).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from gsg_core.batch.jobs import build_jobs
from gsg_core.batch.runner import import_ray, run_batch
from gsg_core.batch.tables import numbers
from gsg_core.errors import GsgError


@dataclass
class BatchBench:
    jobs: int
    cpus: int
    frames: int
    width: int
    height: int
    serial_warmup_s: float
    """The untimed first job in this process (imports, numba kernels)."""
    serial_s: float
    """The N jobs one by one in this process (warm), ``cpus`` threads each."""
    serial_1cpu_s: float
    """The same, one thread each."""
    ray_init_s: float
    """``ray.init`` of the local Ray."""
    ray_warmup_s: float
    """One job on each worker at once (process start, gsg import, numba kernels, the job)."""
    ray_jobs_s: float
    """The N jobs as Ray tasks (one CPU each) on warm workers."""
    speedup: float
    speedup_with_startup: float
    speedup_1cpu: float
    numbers_equal: bool
    failed: int
    """Jobs that failed (serial and Ray together; 0 expected)."""

    def to_dict(self) -> dict:
        return asdict(self)


def _jobs_file(root: Path, name: str, seeds: list[int], frames: int, width: int, height: int,
               final_iterations: int) -> Path:  # fmt: skip
    body = {"scenes": [{"preset": "small", "seed": seeds}],
            "set": [f"source.frames={frames}", f"source.width={width}", f"source.height={height}",
                    f"mapping.final_iterations={final_iterations}"],
            "steps": ["run"]}  # fmt: skip
    path = root / f"{name}.yaml"
    path.write_text(yaml.safe_dump(body), encoding="utf-8")
    return path


def bench_batch(jobs: int = 6, cpus: int = 2, frames: int = 5, width: int = 128, height: int = 96,
                final_iterations: int = 10) -> BatchBench:  # fmt: skip
    """Run the benchmark (module docstring) in a temporary folder."""
    ray = import_ray()
    if ray.is_initialized():
        raise GsgError("gsg bench batch measures Ray's start-up: run it without Ray running in "
                       "this process")
    with tempfile.TemporaryDirectory(prefix="gsg-bench-batch-") as tmp:
        root = Path(tmp)
        size = (frames, width, height, final_iterations)

        def timed(name: str, seeds: list[int], **kw: Any) -> tuple[Any, float]:
            todo = build_jobs(_jobs_file(root, name, seeds, *size), root / name)
            t0 = time.perf_counter()
            rep = run_batch(todo, root / name, show_progress=False, **kw)
            return rep, time.perf_counter() - t0

        n = list(range(jobs))
        _, warm_s = timed("warm", [jobs], serial=True, cpus_per_job=cpus)
        serial, serial_s = timed("serial", n, serial=True, cpus_per_job=cpus)
        _, serial1_s = timed("serial-1cpu", n, serial=True, cpus_per_job=1)
        t0 = time.perf_counter()
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
        try:
            init_s = time.perf_counter() - t0
            _, ray_warm_s = timed("ray-warm", list(range(jobs, jobs + cpus)))
            on_ray, ray_s = timed("ray", n)
        finally:
            ray.shutdown()
    equal = numbers(serial.results["tables"]) == numbers(on_ray.results["tables"])
    return BatchBench(
        jobs, cpus, frames, width, height, warm_s, serial_s, serial1_s, init_s, ray_warm_s,
        ray_s, serial_s / ray_s, serial_s / (init_s + ray_warm_s + ray_s), serial1_s / ray_s, equal,
        serial.count("failed") + on_ray.count("failed"),
    )  # fmt: skip
