"""One batch job in its folder: what a Ray task (or the serial runner) calls.

:func:`run_job` resolves the job's config, writes it (``config.yaml``, ``update_config.yaml``),
runs the steps (gsg_core.batch.steps) and writes ``result.json`` last, atomically: a job folder
with a ``result.json`` whose ``key`` is the job's key is finished. A failing step ends the job:
its cause (one line) goes into ``failed.json`` and the outcome, the traceback into ``job.log``.
"""

from __future__ import annotations

import json
import logging
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from gsg_core.batch.folders import CONFIG, FAILED, JOB_KIND, LOG, RESULT
from gsg_core.batch.jobs import EvalOptions
from gsg_core.batch.steps import STEP_FUNCTIONS, StepContext, plain
from gsg_core.errors import GsgError

log = logging.getLogger("gsg.batch")


def one_line(exc: BaseException, limit: int = 300) -> str:
    """The cause of a failure in one line: gsg's own errors by their message, others with their
    type."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if not isinstance(exc, GsgError):
        text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def outcome(data: dict[str, Any], status: str, cause: str = "", seconds: float = 0.0) -> dict:
    """A job's outcome as plain data (what a Ray task returns)."""
    return {"scene": data["scene"], "variant": data["variant"], "status": status,
            "cause": cause, "seconds": seconds}  # fmt: skip


def run_job(data: dict[str, Any], cpus: int = 1) -> dict[str, Any]:
    """Run the job ``data`` (:meth:`gsg_core.batch.jobs.Job.to_data`) with ``cpus`` torch threads;
    returns its outcome (status ``ok`` or ``failed`` with the cause). A failing job does not
    raise; KeyboardInterrupt does."""
    folder = Path(data["folder"])
    t0 = time.perf_counter()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RESULT).unlink(missing_ok=True)  # a job being run is not finished
    with job_logging(folder / LOG), torch_threads(cpus):
        try:
            results = run_steps(data, folder)
            body = {"kind": JOB_KIND, "key": data["key"], "scene": data["scene"],
                    "variant": data["variant"], "steps": {s: r.metrics for s, r in results.items()},
                    "details": {s: r.details for s, r in results.items()},
                    "seconds": time.perf_counter() - t0, **_where()}  # fmt: skip
            _write_json(folder / RESULT, body)
        except Exception as exc:
            cause = one_line(exc)
            # INFO: the traceback goes to job.log only (the terminal shows warnings during a job)
            log.info("job %s/%s failed: %s", data["scene"], data["variant"], cause, exc_info=True)
            try:
                _write_json(folder / FAILED, {"kind": JOB_KIND, "key": data["key"],
                                              "cause": cause, **_where()})  # fmt: skip
            except OSError as exc2:
                cause += f" (and {folder / FAILED} could not be written: {exc2.strerror})"
            return outcome(data, "failed", cause, time.perf_counter() - t0)
    (folder / FAILED).unlink(missing_ok=True)
    return outcome(data, "ok", seconds=time.perf_counter() - t0)


def run_steps(data: dict[str, Any], folder: Path) -> dict:
    """Resolve the configs, write ``config.yaml`` and run the steps in order; step -> StepResult."""
    from gsg_core.config import load_run_config, write_resolved

    name = f"job {data['scene']}/{data['variant']}"
    config = load_run_config(None, (), base=data["config"], base_origin=name)
    update = None
    if data["update_config"] is not None:
        update = load_run_config(None, (), base=data["update_config"],
                                 base_origin=f"{name}, step update")  # fmt: skip
    write_resolved(config, folder, CONFIG)
    ctx = StepContext(folder, config, update, EvalOptions(**data["eval"]),
                      [tuple(s) for s in data["source_paths"]])  # fmt: skip
    results = {}
    for step in data["steps"]:
        t = time.perf_counter()
        results[step] = STEP_FUNCTIONS[step](ctx)
        log.info("%s: %s done in %.1f s: %s", name, step, time.perf_counter() - t,
                 results[step].metrics)  # fmt: skip
    return results


def _where() -> dict[str, str]:
    return {"host": socket.gethostname(),
            "finished": datetime.now(timezone.utc).isoformat(timespec="seconds")}  # fmt: skip


def _write_json(path: Path, body: dict) -> None:
    from gsg_core.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(plain(body), indent=1) + "\n")


@contextmanager
def job_logging(path: Path) -> Iterator[None]:
    """Send this process's logs (INFO and up) to ``path`` for the block; the handlers already
    there show only warnings meanwhile (a serial batch's terminal is not flooded)."""
    root = logging.getLogger()
    handler = logging.FileHandler(path, mode="w", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    before = root.level, [(h, h.level) for h in root.handlers]
    for h, level in before[1]:
        h.setLevel(max(level, logging.WARNING))
    root.addHandler(handler)
    root.setLevel(min(root.level, logging.INFO))
    try:
        yield
    finally:
        root.removeHandler(handler)
        handler.close()
        root.setLevel(before[0])
        for h, level in before[1]:
            h.setLevel(level)


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch uses ``n`` threads for the block."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(old)
