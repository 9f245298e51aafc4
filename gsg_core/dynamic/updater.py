"""``gsg update``: run a saved map over a new sequence of the (changed) room and write MAP2.

Per frame of the new sequence:

1. pose: the source's pose refined against the map with the Gaussians fixed
   (:class:`gsg_core.mapping.tracking.Tracker`; ground-truth poses pass through);
2. change detection on the objects of the loaded map (:class:`gsg_core.dynamic.changes.ChangeDetector`):
   candidates in the frustum, per-object verdict, multi-frame evidence, deletion of confirmed
   objects with their graph nodes, keyframes cleared;
3. the mapping step of ``gsg run`` (:meth:`gsg_core.mapping.mapper.Mapper.map_frame`): association of the
   detections against the remaining objects, new objects for the rest, densification and
   optimisation. The loaded map's Gaussians are frozen (``Mapper.n_frozen``): only Gaussians added
   during the update are optimised or pruned, so objects the update does not touch keep their
   Gaussians exactly.

The old visit's keyframes are not loaded (``keep_old_keyframes``): they show the room before
changes that are not detected yet, and would pull new geometry towards the old state.

At the end, disappearances and appearances are merged into 'moved' events
(:func:`gsg_core.dynamic.changes.finalize_events`), new objects are classified and added to the scene graph,
and MAP2 is written with :func:`gsg_core.io.store.save_map` plus ``MAP2/changes.jsonl``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gsg_core.dynamic.changes import (
    CHANGES_FILE,  # noqa: F401  (re-exported: the events file's name)
    ChangeDetector,
    ChangeEvent,
    Disappearance,
    announce_events,
    changes_files,
    collect_appearances,
    finalize_events,
)
from gsg_core.errors import SourceError
from gsg_core.gaussians import PARAM_NAMES, Gaussians, object_extents
from gsg_core.geometry import ate_rmse
from gsg_core.interfaces import source_length
from gsg_core.io.prefetch import prefetch
from gsg_core.mapping.tracking import Tracker, frame_tensors

log = logging.getLogger(__name__)


@dataclass
class UpdateResult:
    """Summary of ``run_update``."""

    map_dir: Path
    frames: int
    events: list[ChangeEvent]
    n_gaussians: int
    n_objects: int
    seconds_per_frame: float
    ate_before: float | None
    """ATE (m) of the source's poses against the true poses, where the source has true poses."""
    ate_after: float | None
    """ATE (m) of the poses the update mapped with."""
    unaffected_objects: int
    """Objects of the loaded map that the update neither deleted nor merged."""
    unaffected_changed: int
    """Of those, objects whose original Gaussians differ in any parameter (or were removed)."""
    unaffected_gaussians_added: int
    """Gaussians the update added to those objects (new views of them, not changes)."""
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    """[F,4,4] poses the frames were mapped with."""
    counts: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {
            "map": str(self.map_dir), "frames": self.frames, "events": self.counts,
            "n_gaussians": self.n_gaussians, "n_objects": self.n_objects,
            "seconds_per_frame": self.seconds_per_frame, "ate_before_m": self.ate_before,
            "ate_after_m": self.ate_after, "unaffected_objects": self.unaffected_objects,
            "unaffected_objects_changed": self.unaffected_changed,
            "unaffected_gaussians_added": self.unaffected_gaussians_added,
        }  # fmt: skip


def unaffected_report(
    loaded: Gaussians, final: Gaussians, frozen_rows: int, keep_ids: list[int]
) -> tuple[int, int]:
    """(objects of ``keep_ids`` whose loaded Gaussians differ in ``final``, Gaussians added to them).

    The loaded Gaussians of surviving objects are, in order, the first ``frozen_rows`` rows of
    ``final`` (deletions keep order; additions are appended); each object is compared parameter by
    parameter, exactly.
    """
    keep = torch.tensor(sorted(keep_ids), dtype=loaded.object_ids.dtype)
    a = loaded.select(torch.isin(loaded.object_ids, keep))
    head = final.select(torch.arange(min(frozen_rows, len(final))))
    b = head.select(torch.isin(head.object_ids, keep))
    changed = 0
    for oid in keep_ids:
        sa, sb = a.object_ids == oid, b.object_ids == oid
        if int(sa.sum()) != int(sb.sum()):
            changed += 1
            continue
        if any(not torch.equal(getattr(a, n)[sa], getattr(b, n)[sb]) for n in PARAM_NAMES):
            changed += 1
    tail_ids = final.object_ids[frozen_rows:]
    added = int(torch.isin(tail_ids, keep).sum())
    return changed, added


def box_gap(lo1: np.ndarray, hi1: np.ndarray, lo2: np.ndarray, hi2: np.ndarray) -> float:
    """Euclidean distance between two axis-aligned boxes (0 when they overlap or touch)."""
    per_axis = np.maximum(np.maximum(lo1 - hi2, lo2 - hi1), 0.0)
    return float(np.linalg.norm(per_axis))


def merge_fragments(state, born: dict[int, tuple[int, float]], distance: float,
                    gap: float = 0.0) -> dict[int, tuple[int, float]]:  # fmt: skip
    """Merge objects started during the update that share a label and whose centres lie within
    ``distance`` of each other, or whose boxes are less than ``gap`` apart (0 = not used), into
    the one with the most Gaussians. A small new object that never reaches delta_pix rendered
    pixels is not associated and restarts every frame; a large one (a moved sofa) seen first by
    its far end, while its old self still takes the detections that overlap it, is started twice
    and grows from both pieces. Only new objects are touched (their Gaussians are relabelled,
    observations summed). Returns ``born`` for the surviving ids (earliest frame of each group)."""
    ids = [i for i in sorted(born) if i in state.objects]
    if (distance <= 0 and gap <= 0) or len(ids) < 2:
        return {i: born[i] for i in ids}
    info = {i: object_extents(state.gaussians, i) for i in ids}
    order = sorted(ids, key=lambda i: -info[i][3])

    def close(a: int, b: int) -> bool:
        (c1, lo1, hi1, _), (c2, lo2, hi2, _) = info[a], info[b]
        if not (np.all(np.isfinite(c1)) and np.all(np.isfinite(c2))):
            return False
        if float(np.linalg.norm(c1 - c2)) <= distance:
            return True
        return gap > 0 and box_gap(lo1, hi1, lo2, hi2) < gap

    out: dict[int, tuple[int, float]] = {}
    absorbed: set[int] = set()
    for rep in order:
        if rep in absorbed:
            continue
        out[rep] = born[rep]
        grown = True
        while grown:  # the merged box may now reach a further piece
            grown = False
            for other in order:
                if other == rep or other in absorbed or other in out:
                    continue
                if state.objects[other].label != state.objects[rep].label or not close(rep, other):
                    continue
                o, r = state.objects[other], state.objects[rep]
                state.gaussians.object_ids[state.gaussians.object_ids == other] = rep
                r.n_obs += o.n_obs
                r.label_counts.update(o.label_counts)
                state.objects.remove(other)
                absorbed.add(other)
                out[rep] = min(out[rep], born[other])
                info[rep] = object_extents(state.gaussians, rep)
                grown = True
    return out


def run_update(
    config: Any,
    map_in: str | Path,
    out: str | Path,
    *,
    components: Any = None,
    progress: Any = None,
) -> UpdateResult:
    """Update the map at ``map_in`` with the configured source and write it to ``out``.

    config: a gsg_core.config.RunConfig (mapping, tracking, update, graph sections are used);
    components: gsg_core.pipeline.Components (built from the config when None).
    """
    from gsg_core.graph import scene_graph as sg
    from gsg_core.graph.classify import classify_objects
    from gsg_core.io.store import config_to_dict, load_map, save_map
    from gsg_core.mapping.mapper import Mapper, MapState
    from gsg_core.pipeline import build

    ucfg = config.update
    out = Path(out)
    saved = load_map(map_in, keyframes=ucfg.keep_old_keyframes)
    comps = components or build(config)
    loaded = saved.gaussians.detach()
    state = MapState(
        saved.gaussians,
        saved.objects,
        list(saved.keyframes),
        saved.manifest.frames_seen,
        int(saved.manifest.stats.get("frames_mapped", 0)),
    )
    graph = (
        sg.graph_from_dict(saved.graph, f"{map_in}/scene_graph.json")
        if saved.graph
        else sg.build_scene_graph(state.objects, state.gaussians, config.graph)
    )
    loaded_ids = set(state.objects.ids())
    first_new_id = state.objects.next_id
    # no final pass in an update (the loaded map is frozen): keep no views for one
    mcfg = replace(config.mapping, depth_error_factor=ucfg.depth_error_factor,
                   final_views="keyframes")  # fmt: skip
    mapper = Mapper(mcfg, comps.renderer, state)
    mapper.n_frozen = len(state.gaussians)
    tracker = Tracker(comps.renderer, config.tracking)
    detector = ChangeDetector(
        ucfg,
        comps.renderer,
        config.graph,
        judge_ids=None if ucfg.judge_new_objects else loaded_ids.__contains__,
    )
    gone: list[Disappearance] = []
    born: dict[int, tuple[int, float]] = {}
    src_poses, gt_poses, used_poses, secs = [], [], [], []
    reader = frames = prefetch(comps.source, config.mapping.prefetch_frames)
    if progress is not None:
        frames = progress(frames, total=source_length(comps.source), desc="updating")
    n = 0
    for frame in frames:
        if config.mapping.max_frames and n >= config.mapping.max_frames:
            break
        t0 = time.perf_counter()
        rgb, depth = frame_tensors(frame)
        pose = tracker.track(frame, state.gaussians, rgb, depth)
        refined_ok = (
            not tracker.results
            or tracker.results[-1].refined
            or frame.pose_source.value == "ground_truth"
        )
        if refined_ok:
            gone += detector.step_mapper(frame, pose, rgb, depth, mapper, graph).deleted
        dets = comps.perception(frame)
        mapper.map_frame(frame, dets, pose)
        for oid in state.objects.ids():
            if oid >= first_new_id and oid not in born:
                born[oid] = (frame.index, frame.timestamp)
        secs.append(time.perf_counter() - t0)
        used_poses.append(pose)
        if frame.pose is not None:
            src_poses.append(frame.pose)
        if frame.gt_pose is not None:
            gt_poses.append(frame.gt_pose)
        n += 1
    reader.close()  # stops the read-ahead thread after a max_frames break
    if n == 0:
        raise SourceError(f"the source ({config.source.type}) gave no frames")

    # appearances: objects started during the update, still present, seen often enough
    born = merge_fragments(state, born, ucfg.fragment_distance, ucfg.fragment_gap)
    new = collect_appearances(state.gaussians, state.objects, born, ucfg)
    events, rows = finalize_events(gone, new, state, ucfg, mapper.n_frozen)
    mapper.n_frozen -= rows  # carried objects still in the map lost their old Gaussians

    # scene graph: classify the new objects, then add them (moved ones come back under their id)
    fresh = [o for o in state.objects if o.id not in graph]
    if fresh and comps.llm is not None:
        classify_objects([o for o in fresh if o.category is None], comps.llm)
    pts_all = sg.nodes_from_table(state.objects, state.gaussians)[1]
    for o in sorted(fresh, key=lambda o: (o.category != "Asset", o.id)):
        node, _ = sg.object_node(o, state.gaussians)
        sg.add_object(graph, node, config.graph, pts_all)
    # objects whose Gaussians grew keep an up-to-date node (centre, box, count)
    for o in state.objects:
        if o.id in graph and o not in fresh:
            node, _ = sg.object_node(o, state.gaussians)
            if node.n_gaussians != graph.nodes[o.id].get("n_gaussians"):
                sg.update_object(graph, node, config.graph, pts_all)

    merged_ids = {e.object_id for e in events if e.type == "moved"}
    deleted_ids = {d.object_id for d in gone}
    keep_ids = sorted(
        i for i in loaded_ids if i in state.objects and i not in merged_ids and i not in deleted_ids
    )
    changed, added = unaffected_report(loaded, state.gaussians, mapper.n_frozen, keep_ids)

    state.frames_seen += n
    stats = {
        **saved.manifest.stats,
        "update_frames": n,
        "update_seconds_per_frame": float(np.mean(secs)),
    }
    save_map(
        out,
        state.gaussians,
        state.objects,
        frames_seen=state.frames_seen,
        graph=sg.graph_to_dict(graph),
        config=config_to_dict(config),
        keyframes=state.keyframes,
        stats=stats,
        extra_files=changes_files(events),  # in the map's atomic swap
    )
    announce_events(events)

    def ate(a: list, b: list) -> float | None:
        return ate_rmse(np.stack(a), np.stack(b)) if a and len(a) == len(b) == n else None

    counts = {t: sum(e.type == t for e in events) for t in ("disappeared", "appeared", "moved")}
    return UpdateResult(
        map_dir=out, frames=n, events=events, n_gaussians=len(state.gaussians),
        n_objects=len(state.objects), seconds_per_frame=float(np.mean(secs)),
        ate_before=ate(src_poses, gt_poses), ate_after=ate(used_poses, gt_poses),
        unaffected_objects=len(keep_ids), unaffected_changed=changed,
        unaffected_gaussians_added=added, poses=np.stack(used_poses), counts=counts,
    )  # fmt: skip
