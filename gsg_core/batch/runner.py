"""Running a batch: the jobs not finished yet, on Ray or one by one in this process.

:func:`run_batch` checks the batch folder (gsg_core.batch.folders) before any work, holds its
lock, skips every job whose ``result.json`` is complete with the job's key, runs the others
(Ray tasks with ``num_cpus=cpus_per_job``, or in this process with ``serial``), shows a progress
bar over jobs on a terminal, reports a failing job's cause without stopping the others, and
writes the tables (gsg_core.batch.tables). On Ray a job runs :func:`gsg_core.batch.job.run_job`
in a worker process; a worker that dies fails that job only.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gsg_core.batch.folders import check_batch_dir, write_marker
from gsg_core.batch.job import one_line, outcome, run_job
from gsg_core.batch.jobs import Job
from gsg_core.batch.tables import finished_result, write_tables
from gsg_core.errors import ConfigError, GsgError
from gsg_core.io.outputs import output_lock

log = logging.getLogger("gsg.batch")

RAY_MISSING = ("gsg batch runs its jobs on Ray, which is not installed here: pip install "
               "'gsg[batch]' (or pip install 'ray>=2.9'); --serial runs them one by one in this "
               "process without it")  # fmt: skip


@dataclass
class BatchReport:
    """What a batch did."""

    out: Path
    outcomes: list[dict[str, Any]] = field(default_factory=list)
    """One per job, in the jobs' order: scene, variant, status (ok, failed, skipped), cause,
    seconds."""
    results: dict[str, Any] = field(default_factory=dict)
    """The body of ``results.json`` (job statuses and tables)."""
    seconds: float = 0.0
    """Wall time of running the jobs (Ray's start-up included)."""

    def count(self, status: str) -> int:
        return sum(o["status"] == status for o in self.outcomes)

    @property
    def ok(self) -> bool:
        return self.count("failed") == 0


def import_ray() -> Any:
    """The ray module; ConfigError saying how to install it when it is missing."""
    try:
        import ray
    except ImportError:
        raise ConfigError(RAY_MISSING) from None
    return ray


def run_batch(
    jobs: list[Job],
    out: str | Path,
    *,
    serial: bool = False,
    address: str | None = None,
    cpus_per_job: int = 1,
    show_progress: bool = True,
) -> BatchReport:
    """Run the unfinished ``jobs`` into ``out`` and write the tables (module docstring).

    Ray: an already initialised Ray is used as it is; otherwise ``ray.init(address=address)``
    (None: a local Ray on this machine), shut down at the end.
    """
    if cpus_per_job < 1:
        raise ConfigError(f"--cpus-per-job must be >= 1, got {cpus_per_job}")
    if serial and address is not None:
        raise ConfigError("--address is for Ray; --serial runs the jobs in this process")
    ray = None if serial else import_ray()
    out = check_batch_dir(out, jobs)
    report = BatchReport(Path(out))
    with output_lock(out):
        Path(out).mkdir(parents=True, exist_ok=True)
        write_marker(Path(out))
        done = {j.name for j in jobs if finished_result(j) is not None}
        todo = [j for j in jobs if j.name not in done]
        if done:
            log.info("%d of %d jobs are finished already: skipped", len(done), len(jobs))
        t0 = time.perf_counter()
        ran: dict[str, dict] = {}
        if todo:
            results = (_serial(todo, cpus_per_job) if ray is None
                       else _on_ray(ray, todo, address, cpus_per_job))  # fmt: skip
            with closing(results):  # an interrupt cancels the Ray tasks and stops Ray at once
                for o in _progress(results, len(todo), show_progress):
                    ran[f"{o['scene']}/{o['variant']}"] = o
                    if o["status"] == "failed":
                        log.error("job %s/%s failed: %s", o["scene"], o["variant"], o["cause"])
        report.seconds = time.perf_counter() - t0
        for j in jobs:
            skipped = outcome(j.to_data(), "skipped")
            report.outcomes.append(ran.get(j.name, skipped))
        report.results = write_tables(Path(out), jobs)
    return report


def _serial(todo: list[Job], cpus: int) -> Iterator[dict]:
    for j in todo:
        yield run_job(j.to_data(), cpus)


def _on_ray(ray: Any, todo: list[Job], address: str | None, cpus: int) -> Iterator[dict]:
    """The jobs as Ray tasks; outcomes as they finish."""
    started = not ray.is_initialized()
    if started:
        try:
            local = {"include_dashboard": False} if address is None else {}
            ray.init(address=address, log_to_driver=False, **local)
        except Exception as exc:  # ConnectionError, ValueError, RuntimeError of Ray's start
            where = f"at {address}" if address else "on this machine"
            raise GsgError(f"cannot start or reach Ray {where}: {one_line(exc)}") from None
    pending: dict[Any, Job] = {}
    try:
        task = ray.remote(num_cpus=cpus, max_retries=0)(run_job)
        pending = {task.remote(j.to_data(), cpus): j for j in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # the worker died (killed, out of memory, crashed)
                    yield outcome(job.to_data(), "failed", f"the Ray task failed: {one_line(exc)}")
    finally:
        for ref in pending:  # interrupted: stop what is still queued or running
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _progress(items: Iterator[dict], total: int, show: bool) -> Iterator[dict]:
    """``items`` with a progress bar over jobs on stderr (only on a terminal, logs not
    quieted); log lines go above the bar."""
    quiet = (not show or not (sys.stdout.isatty() and sys.stderr.isatty())
             or logging.getLogger().level > logging.INFO)  # fmt: skip
    if quiet:
        yield from items
        return
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm(), tqdm(total=total, desc="jobs", unit="job", file=sys.stderr,
                                       dynamic_ncols=True) as bar:  # fmt: skip
        failed = 0
        for o in items:
            failed += o["status"] == "failed"
            if failed:
                bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
            yield o
