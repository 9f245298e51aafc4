"""The results of a batch gathered into one table per step: rows are scenes, then the mean;
columns are variants × the step's metrics (gsg_core.batch.steps.METRICS).

Written atomically into the batch folder:

- ``results.json``: ``{"jobs": [...status of every job...], "tables": {step: table}}``, a table
  being ``{"step", "metrics", "variants", "scenes", "cells": {scene: {variant: {metric: value}
  or null}}, "mean": {variant: {metric: value}}, "mean_n": {variant: {metric: n}}}`` (null: the
  job failed or has not run);
- ``results.csv``: one row per number: ``step,scene,variant,metric,value`` (scene ``mean`` for
  the means);
- ``results.md``: one Markdown table per step, like a paper's.

A mean is over the scenes that have the value; where that is fewer than all scenes, the Markdown
marks it with ``*``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from gsg_core.batch.folders import FAILED, JOB_KIND, RESULT
from gsg_core.batch.steps import METRICS, TIMING_METRICS
from gsg_core.io.atomic import atomic_write_text, read_marker

TABLE_FILES = ("results.json", "results.csv", "results.md")


def finished_result(job: Any) -> dict | None:
    """The job's ``result.json`` when it is complete and made by this job (same key, every
    step), else None."""
    data, _ = read_marker(job.folder, RESULT)
    if data is None or data.get("kind") != JOB_KIND or data.get("key") != job.key():
        return None
    steps = data.get("steps")
    if not isinstance(steps, dict) or any(s not in steps for s in job.steps):
        return None
    return data


def job_status(job: Any) -> dict[str, str]:
    """``{"scene", "variant", "status", "cause"}`` of a job from its folder: ok (finished),
    failed (its failed.json, same key) or missing (not run yet, or run with another config)."""
    base = {"scene": job.scene, "variant": job.variant}
    if finished_result(job) is not None:
        return {**base, "status": "ok", "cause": ""}
    data, _ = read_marker(job.folder, FAILED)
    if data is not None and data.get("kind") == JOB_KIND and data.get("key") == job.key():
        return {**base, "status": "failed", "cause": str(data.get("cause", ""))}
    return {**base, "status": "missing", "cause": ""}


def build_tables(jobs: list[Any]) -> dict[str, dict[str, Any]]:
    """step -> table (module docstring) from the jobs' finished results."""
    results = {(j.scene, j.variant): finished_result(j) for j in jobs}
    scenes = list(dict.fromkeys(j.scene for j in jobs))
    variants = list(dict.fromkeys(j.variant for j in jobs))
    steps = list(dict.fromkeys(s for j in jobs for s in j.steps))
    tables = {}
    for step in steps:
        metrics = list(METRICS[step])
        cells: dict[str, dict[str, Any]] = {}
        for sc in scenes:
            cells[sc] = {}
            for v in variants:
                r = results.get((sc, v))
                vals = (r or {}).get("steps", {}).get(step)
                cells[sc][v] = None if vals is None else {m: vals.get(m) for m in metrics}
        mean: dict[str, dict[str, Any]] = {v: {} for v in variants}
        mean_n: dict[str, dict[str, int]] = {v: {} for v in variants}
        for v in variants:
            for m in metrics:
                have = [c[v][m] for c in cells.values() if c[v] is not None and c[v][m] is not None]
                mean[v][m] = math.fsum(have) / len(have) if have else None
                mean_n[v][m] = len(have)
        tables[step] = {"step": step, "metrics": metrics, "variants": variants, "scenes": scenes,
                        "cells": cells, "mean": mean, "mean_n": mean_n}  # fmt: skip
    return tables


def numbers(tables: dict[str, dict[str, Any]], timings: bool = False) -> dict[tuple, Any]:
    """(step, scene, variant, metric) -> value of every cell of ``tables`` (the means left out;
    wall times only with ``timings``): what two runs of the same jobs must agree on."""
    return {(step, sc, v, m): val
            for step, t in tables.items() for sc, row in t["cells"].items()
            for v, cell in row.items() for m, val in (cell or {}).items()
            if timings or m not in TIMING_METRICS}  # fmt: skip


def fmt(v: Any) -> str:
    """A table number: integers as they are, others with 2 decimals from 1 up (4 below)."""
    if v is None:
        return "–"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) < 1e15):
        return str(int(v))
    return f"{v:.2f}" if abs(v) >= 1 else f"{v:.4f}"


def markdown(tables: dict[str, dict[str, Any]], statuses: list[dict[str, str]]) -> str:
    """One Markdown table per step (rows: scenes, then the mean; columns: variant: metric)."""
    failed = {(s["scene"], s["variant"]): s["status"] for s in statuses if s["status"] != "ok"}
    parts = []
    for step, t in tables.items():
        cols = [(v, m) for v in t["variants"] for m in t["metrics"]]
        head = "| scene | " + " | ".join(f"{v}: {m}" for v, m in cols) + " |"
        lines = [f"### {step}", "", head, "|" + " --- |" * (len(cols) + 1)]
        for sc in t["scenes"]:
            row = []
            for v, m in cols:
                cell = t["cells"][sc][v]
                row.append(failed.get((sc, v), "–") if cell is None else fmt(cell[m]))
            lines.append(f"| {sc} | " + " | ".join(row) + " |")
        n = len(t["scenes"])
        means = [fmt(t["mean"][v][m]) + ("*" if 0 < t["mean_n"][v][m] < n else "")
                 for v, m in cols]  # fmt: skip
        lines.append("| **mean** | " + " | ".join(means) + " |")
        parts.append("\n".join(lines))
    note = "\n\n`*`: the mean of the scenes that have the value (the others failed or have none)."
    return "\n\n".join(parts) + note + "\n"


def csv_text(tables: dict[str, dict[str, Any]]) -> str:
    """Every number as one row ``step,scene,variant,metric,value``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["step", "scene", "variant", "metric", "value"])
    for step, t in tables.items():
        for sc in t["scenes"]:
            for v in t["variants"]:
                cell = t["cells"][sc][v]
                for m in t["metrics"]:
                    w.writerow([step, sc, v, m, "" if cell is None or cell[m] is None else cell[m]])
        for v in t["variants"]:
            for m in t["metrics"]:
                w.writerow([step, "mean", v, m, "" if t["mean"][v][m] is None else t["mean"][v][m]])
    return buf.getvalue()


def write_tables(out: Path, jobs: list[Any]) -> dict[str, Any]:
    """Gather the jobs' results and write :data:`TABLE_FILES` into ``out``; returns the
    ``results.json`` body."""
    statuses = [job_status(j) for j in jobs]
    tables = build_tables(jobs)
    body = {"jobs": statuses, "tables": tables}
    atomic_write_text(out / "results.json", json.dumps(body, indent=1) + "\n")
    atomic_write_text(out / "results.csv", csv_text(tables))
    atomic_write_text(out / "results.md", markdown(tables, statuses))
    return body
