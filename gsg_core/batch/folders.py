"""Where ``gsg batch`` may write: gsg's output rules (gsg_core.io.outputs) for a batch folder.

A batch writes ``--out DIR`` bit by bit and never deletes what it did not write. Before any job
starts, :func:`check_batch_dir` refuses (ConfigError naming the path and why):

- a ``DIR`` that is not missing, not empty and not a batch folder (one holding
  :data:`MARKER`, which the batch writes first); a missing or empty ``DIR`` must pass
  :func:`gsg_core.io.outputs.check_output` (not the current folder, not nesting with a source);
- a job folder ``DIR/<scene>/<variant>`` that holds anything but what a job writes
  (:data:`JOB_ENTRIES`, the build, old and lock names gsg keeps beside a map, the temporary names
  of an atomic write), or a ``result.json``/``failed.json`` that is not a job's;
- a job's map folders (``map``, ``updated``) that check_output refuses (a gsg map is replaced).

The batch holds :func:`gsg_core.io.outputs.output_lock` on ``DIR`` while it runs; a job holds
the lock of each map it writes.
"""

from __future__ import annotations

import json
import re
from datetime import datetime, timezone
from pathlib import Path

from gsg_core import __version__
from gsg_core.batch.steps import MAP_DIR, UPDATED_DIR
from gsg_core.errors import ConfigError
from gsg_core.io.atomic import atomic_write_text, foreign_problem, read_marker, real_target
from gsg_core.io.outputs import check_output

MARKER = ".gsg-batch.json"
"""The file that makes a folder a batch folder: ``{"kind": "gsg-batch", "gsg_version",
"created"}``."""

BATCH_KIND, JOB_KIND = "gsg-batch", "gsg-batch-job"
"""``kind`` of the marker and of a job's ``result.json``/``failed.json``."""

RESULT, FAILED, LOG = "result.json", "failed.json", "job.log"
CONFIG, UPDATE_CONFIG = "config.yaml", "update_config.yaml"

JOB_ENTRIES = frozenset({CONFIG, UPDATE_CONFIG, MAP_DIR, UPDATED_DIR, RESULT, FAILED, LOG})
"""What a job writes in its folder."""

_BESIDE = re.compile(
    rf"\.({MAP_DIR}|{UPDATED_DIR})\.(new\.[a-z0-9_]{{8}}|old|lock)"
    rf"|\.({'|'.join(re.escape(n) for n in sorted(JOB_ENTRIES))})\.[A-Za-z0-9_]+\.tmp"
)
"""gsg's own names beside a job's entries: a map's build, old and lock folders/files, and the
temporary file of an atomic write."""


def job_folder_problem(folder: Path) -> str | None:
    """None when a job may write into ``folder`` (missing, or holding only what jobs write),
    else why not."""
    if not folder.exists():
        return None
    if not folder.is_dir():
        return "it is a file, not a folder"
    names = {p.name for p in folder.iterdir()}
    why = foreign_problem({n for n in names if n not in JOB_ENTRIES and not _BESIDE.fullmatch(n)})
    if why is not None:
        return why
    for name in (RESULT, FAILED):
        if name in names:
            data, bad = read_marker(folder, name)
            if data is None or data.get("kind") != JOB_KIND:
                return bad or f"its {name} is not a gsg batch job's (kind {data.get('kind')!r})"
    return None


def check_batch_dir(out: str | Path, jobs: list) -> Path:
    """Refuse, before any work, a ``--out`` the batch may not write (module docstring)."""
    out = Path(out)
    sources = [s for j in jobs for s in j.source_paths]
    real = real_target(out)
    if real.is_dir() and any(real.iterdir()):
        marker, why = read_marker(real, MARKER)
        if marker is None or marker.get("kind") != BATCH_KIND:
            why = why or f"its {MARKER} says kind {marker.get('kind')!r}"
            raise ConfigError(f"--out {out}: refusing to write there: it is not empty and not a "
                              f"batch folder ({why}); choose a new or empty folder")  # fmt: skip
    else:
        check_output(out, sources=sources)
    for j in jobs:
        why = job_folder_problem(j.folder)
        if why is not None:
            raise ConfigError(f"--out {out}: refusing to write job {j.name} into {j.folder}: {why}")
        names = [MAP_DIR, *([UPDATED_DIR] if j.update_config is not None else [])]
        for name in names:
            check_output(j.folder / name, flag=f"job {j.name}:", sources=j.source_paths,
                         inputs=[("the run's map", j.folder / MAP_DIR)] if name != MAP_DIR else [])  # fmt: skip
    return out


def write_marker(out: Path) -> None:
    """Write :data:`MARKER` into ``out`` unless it is there."""
    if not (out / MARKER).is_file():
        body = {"kind": BATCH_KIND, "gsg_version": __version__,
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}  # fmt: skip
        atomic_write_text(out / MARKER, json.dumps(body, indent=2) + "\n")
