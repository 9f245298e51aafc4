"""The steps of a batch job and the numbers each reports.

A job runs ``run`` first (``gsg run`` into ``JOB/map``), then its other steps in the order the
jobs file gives:

- ``update``: ``gsg update`` of the run's map with the scene's changed visit into
  ``JOB/updated`` (with ``changes.jsonl``);
- ``eval recon`` / ``eval semseg`` / ``eval graph``: the metrics of ``gsg eval recon|semseg|graph``
  of the latest map (the updated one once ``update`` has run) against its own source; semseg and
  graph take their ground truth from that source (the synthetic source, or a folder written by
  ``gsg synth``);
- ``eval changes``: the latest map's ``changes.jsonl`` against the true changes of its source
  (``gsg_core.evaluation.changes.match_changes``).

Each step returns its numbers as a flat ``{metric: number or None}`` (the columns of the tables,
:data:`METRICS`) and its full output as plain data (kept in ``result.json``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

STEPS = ("run", "update", "eval recon", "eval semseg", "eval graph", "eval changes")
"""Every step a job may have."""

METRICS: dict[str, tuple[str, ...]] = {
    "run": ("n_gaussians", "n_objects", "frames_mapped", "seconds_per_frame"),
    "update": ("disappeared", "moved", "appeared", "n_gaussians", "n_objects", "ate_before_cm",
               "ate_after_cm", "seconds_per_frame"),  # fmt: skip
    "eval recon": ("psnr", "ssim", "depth_l1_cm", "held_out_psnr", "held_out_ssim",
                   "held_out_depth_l1_cm"),  # fmt: skip
    "eval semseg": ("miou", "macc", "fmiou"),
    "eval graph": ("category_accuracy", "on_precision", "on_recall"),
    "eval changes": ("disappear", "relocate", "appear", "total", "false_events"),
}
"""The numbers each step reports, in table order."""

TIMING_METRICS = frozenset({"seconds_per_frame"})
"""Metrics that are wall times (they differ between runs of the same job)."""

MAP_DIR, UPDATED_DIR = "map", "updated"
"""The folders of a job's maps."""


@dataclass
class StepContext:
    """What the steps of one job share."""

    folder: Path
    config: Any
    """The run's RunConfig."""
    update_config: Any | None
    eval: Any
    """EvalOptions."""
    sources: list[tuple[str, str]] = field(default_factory=list)
    map_dir: Path | None = None
    """The latest map (the run's, then the update's)."""
    map_config: Any | None = None
    """The RunConfig whose source made the latest map."""
    frames: int = 0
    """Frames of that source the latest map has seen."""
    holdout_every: int = 0
    """Held-out frames of the latest map (an update holds none out)."""


@dataclass
class StepResult:
    metrics: dict[str, float | None]
    details: dict[str, Any]


def number(v: Any) -> float | int | None:
    """A finite number as a plain int/float, else None."""
    if v is None or isinstance(v, bool):
        return None
    v = v.item() if isinstance(v, np.generic) else v
    if isinstance(v, int):
        return v
    return float(v) if isinstance(v, float) and math.isfinite(v) else None


def plain(obj: Any) -> Any:
    """``obj`` as JSON-safe plain data (non-finite numbers become None)."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, (np.ndarray, tuple, list)):
        return [plain(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return str(obj) if isinstance(obj, Path) else obj


def _checked_output(ctx: StepContext, name: str, inputs: list[tuple[str, Path]]) -> Path:
    from gsg_core.io.outputs import check_output

    return check_output(ctx.folder / name, flag="job output", sources=ctx.sources,
                        inputs=inputs)  # fmt: skip


def step_run(ctx: StepContext) -> StepResult:
    from gsg_core.io.outputs import output_lock
    from gsg_core.run import run_mapping, summary_dict

    out = _checked_output(ctx, MAP_DIR, [])
    with output_lock(out):
        res = run_mapping(ctx.config, out)
    ctx.map_dir, ctx.map_config, ctx.frames = out, ctx.config, res.frames_seen
    ctx.holdout_every = ctx.config.mapping.holdout_every
    s = summary_dict(res)
    return StepResult({k: number(s[k]) for k in METRICS["run"]}, plain(s))


def step_update(ctx: StepContext) -> StepResult:
    from gsg_core.config import write_resolved
    from gsg_core.io.outputs import output_lock
    from gsg_core.run import run_update

    write_resolved(ctx.update_config, ctx.folder, "update_config.yaml")
    out = _checked_output(ctx, UPDATED_DIR, [("the run's map", ctx.map_dir)])
    with output_lock(out):
        res = run_update(ctx.update_config, ctx.map_dir, out)
    ctx.map_dir, ctx.map_config, ctx.frames, ctx.holdout_every = out, ctx.update_config, res.frames, 0
    s = res.summary()
    cm = lambda v: None if v is None else 100.0 * v  # noqa: E731
    m = {**res.counts, "n_gaussians": res.n_gaussians, "n_objects": res.n_objects,
         "ate_before_cm": cm(res.ate_before), "ate_after_cm": cm(res.ate_after),
         "seconds_per_frame": res.seconds_per_frame}  # fmt: skip
    return StepResult({k: number(m.get(k)) for k in METRICS["update"]},
                      plain({**s, "changes": [e.to_json() for e in res.events]}))  # fmt: skip


def _truth(ctx: StepContext, what: str) -> Any:
    """The ground truth of the latest map's source; SourceError when it has none."""
    from gsg_core.errors import SourceError
    from gsg_core.io.synth import source_ground_truth
    from gsg_core.pipeline import build_one

    gt = source_ground_truth(build_one(ctx.map_config, "source"))
    if gt is None or (what == "semantic points" and gt.semantic is None):
        raise SourceError(f"the source ({ctx.map_config.source.type}) of {ctx.map_dir} has no "
                          f"ground-truth {what}")  # fmt: skip
    return gt


def step_eval_recon(ctx: StepContext) -> StepResult:
    from gsg_core.evaluation.recon import evaluate_recon
    from gsg_core.io.map_render import mapped_poses
    from gsg_core.io.store import load_map
    from gsg_core.pipeline import build_one

    saved = load_map(ctx.map_dir)
    res = evaluate_recon(
        build_one(ctx.map_config, "renderer"), saved.gaussians,
        build_one(ctx.map_config, "source"), frames_seen=ctx.frames,
        holdout_every=ctx.holdout_every, train_every=ctx.eval.recon_train_every,
        mapped_poses=mapped_poses(saved),
    )  # fmt: skip
    m = {}
    for split, prefix in (("train", ""), ("held_out", "held_out_")):
        for k in ("psnr", "ssim", "depth_l1_cm"):
            m[prefix + k] = number(res[split].get(k)) if res[split]["n_views"] else None
    return StepResult(m, plain(res))


def step_eval_semseg(ctx: StepContext) -> StepResult:
    from gsg_core.evaluation.semseg import evaluate_semseg
    from gsg_core.io.store import load_map
    from gsg_core.pipeline import build_one

    gt = _truth(ctx, "semantic points").semantic
    saved = load_map(ctx.map_dir)
    res = evaluate_semseg(saved.gaussians, saved.objects, gt, build_one(ctx.map_config, "embedder"))
    return StepResult({k: number(res[k]) for k in METRICS["eval semseg"]}, plain(res))


def step_eval_graph(ctx: StepContext) -> StepResult:
    from gsg_core.evaluation.graph import evaluate_graph
    from gsg_core.evaluation.retrieval import match_ground_truth
    from gsg_core.graph.retrieval import read_query_map
    from gsg_core.pipeline import build_one

    gt = _truth(ctx, "objects").by_id()
    qmap = read_query_map(ctx.map_dir, ctx.map_config.graph, build_one(ctx.map_config, "llm"))
    res = evaluate_graph(qmap, gt, match_ground_truth(gt, qmap, ctx.eval.graph_margin))
    e = res["on_edges"]
    m = {"category_accuracy": res["category_accuracy"], "on_precision": e["precision"],
         "on_recall": e["recall"]}  # fmt: skip
    return StepResult({k: number(v) for k, v in m.items()}, plain(res))


def step_eval_changes(ctx: StepContext) -> StepResult:
    from gsg_core.dynamic.changes import CHANGES_FILE, read_events
    from gsg_core.errors import MapFormatError
    from gsg_core.evaluation.changes import match_changes

    path = ctx.map_dir / CHANGES_FILE
    if not path.is_file():
        raise MapFormatError(f"{path}: missing: the map was made without change detection (add "
                             "the 'update' step, or update.detect_changes=true)")  # fmt: skip
    truth = _truth(ctx, "changes").changes
    res = match_changes(read_events(path), truth, ctx.eval.changes_max_distance)
    m = {**res.rates(), "false_events": res.false_events}
    details = {"rates": res.rates(), "total": res.total, "detected": res.detected,
               "false_events": res.false_events, "relocate_split": res.relocate_split,
               "missed": res.missed, "false": res.false}  # fmt: skip
    return StepResult({k: number(m[k]) for k in METRICS["eval changes"]}, plain(details))


STEP_FUNCTIONS: dict[str, Callable[[StepContext], StepResult]] = {
    "run": step_run,
    "update": step_update,
    "eval recon": step_eval_recon,
    "eval semseg": step_eval_semseg,
    "eval graph": step_eval_graph,
    "eval changes": step_eval_changes,
}
