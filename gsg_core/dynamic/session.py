"""Change detection over one run: what disappeared (judged before each frame is mapped), what was
born, and the events both make at the end.

The run loop (gsg_core.run) uses one :class:`ChangeSession` in ``gsg update`` and in ``gsg run``
with ``update.detect_changes``. Both follow one rule: the objects the run started that count as
*born* (new in a place the map had seen) are the appearance candidates, and they are not judged
(their geometry is still being built; ``update.judge_new_objects`` judges them too); every other
object is judged. The two differ only in how a new object counts as born (``born``):

- ``"after_first_id"`` (``gsg update``): every object started during the update (ids from the
  loaded map's next id on); the loaded map's objects are judged (``judge_ids``);
- ``"over_map"`` (within one run, where nothing marks a second visit): an object started where the
  map already rendered a surface over at least ``appeared_over_map`` of its first mask and that an
  earlier view saw through (it stands where the map saw something else: a late first detection
  of an object that was always there was seen *at* its place); or started where an object
  deleted earlier in the run stood (its box overlaps that object's box: the deleted Gaussians
  leave a hole the map had seen, as when a relocated object is put where a removed one was); or
  made of the Gaussians a deleted object gained while its evidence grew
  (``update.keep_new_geometry``). Objects started on space never seen are just first seen.

New fragments of one born object are merged before appearances are collected
(``merge_fragments``, gsg_core.dynamic.fragments).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import networkx as nx
import numpy as np
import torch

from gsg_core.dynamic.changes import (
    ChangeDetector,
    ChangeEvent,
    Disappearance,
    UpdateConfig,
    collect_appearances,
    colour_fields,
    depths_seen,
    drop_views_before,
    finalize_events,
)
from gsg_core.dynamic.fragments import box_gap, merge_fragments
from gsg_core.gaussians import object_extents
from gsg_core.graph.scene_graph import GraphConfig
from gsg_core.mapping.mapper import FrameReport, MapState
from gsg_core.rendering import Renderer
from gsg_core.types import Frame

BornRule = Literal["after_first_id", "over_map"]

MIN_SEEN_POINTS = 10
"""An earlier view tells whether a new object's place was seen empty only when it sees at least
this many of the object's Gaussians unoccluded (in front of or on its observed surface)."""


class ChangeSession:
    """Disappearances and births of one run, and the events they make."""

    def __init__(
        self,
        cfg: UpdateConfig,
        renderer: Renderer,
        graph_cfg: GraphConfig,
        *,
        born: BornRule,
        first_new_id: int = 0,
        judge_ids: Callable[[int], bool] | None = None,
        merge_fragments: bool = False,
    ) -> None:
        self.cfg = cfg
        self.detector = ChangeDetector(cfg, renderer, graph_cfg,
                                       judge_ids=judge_ids or self.judged)  # fmt: skip
        self.born_rule: BornRule = born
        self.first_new_id = first_new_id
        self.merge = merge_fragments
        self.gone: list[Disappearance] = []
        """Objects deleted so far (confirmed changed)."""
        self.born: dict[int, tuple[int, float]] = {}
        """New object id -> (frame index, timestamp) of its birth."""
        self.colours: dict[int, dict] = {}
        """Born object id -> its colour fields after the last mapped frame (``over_map``)."""

    def judged(self, oid: int) -> bool:
        """Whether object ``oid`` is judged (when no ``judge_ids`` is given): every object but
        the born ones, unless ``judge_new_objects``."""
        return self.cfg.judge_new_objects or oid not in self.born

    def before_frame(self, state: MapState, frame: Frame, pose: np.ndarray, rgb: torch.Tensor,
                     depth: torch.Tensor, graph: nx.DiGraph | None) -> None:  # fmt: skip
        """Judge the map's objects in this view (rgb [H,W,3] in [0,1], depth [H,W] metres, ``pose``
        [4,4] camera-to-world) and delete those confirmed changed from ``state`` and ``graph``."""
        if len(state.gaussians) == 0:
            return
        fc = self.detector.step(frame.index, frame.timestamp, frame.camera, pose, rgb, depth,
                                state, graph)  # fmt: skip
        self.gone += fc.deleted
        for d in fc.deleted:  # the geometry it gained while its evidence grew: where it is now
            if d.kept_as is not None and self.born_rule == "over_map":
                self.born.setdefault(d.kept_as, (frame.index, frame.timestamp))

    def after_frame(self, state: MapState, frame: Frame, report: FrameReport) -> None:
        """Note the objects born in the frame just mapped."""
        if self.born_rule == "over_map":
            came = [oid for oid, frac in report.new_over_map.items()
                    if (frac >= self.cfg.appeared_over_map and self._seen_empty(state, oid))
                    or self._where_one_was_deleted(state, oid)]  # fmt: skip
            for oid in came:
                self.born.setdefault(oid, (frame.index, frame.timestamp))
                # the views from before it came show its place empty
                pts = state.gaussians.means[state.gaussians.object_ids == oid]
                drop_views_before(state, pts.detach().cpu().numpy(), frame.index)
            # colours as mapped frame by frame, like those of the deleted objects (the final
            # pass refits every object to the views of the whole run)
            self.colours = {oid: colour_fields(state.gaussians, oid) for oid in self.born
                            if oid in state.objects}  # fmt: skip
            return
        for oid in state.objects.ids():
            if oid >= self.first_new_id and oid not in self.born:
                self.born[oid] = (frame.index, frame.timestamp)

    def _seen_empty(self, state: MapState, oid: int) -> bool:
        """Whether an earlier view (a kept keyframe or final-pass view) saw through where object
        ``oid`` now stands: of its Gaussians that view sees unoccluded, at least
        ``appeared_over_map`` lie in front of the surface it observed (beyond the depth
        tolerance), the rest on it. An object first detected late was seen *at* its place."""
        pts = state.gaussians.means[state.gaussians.object_ids == oid].detach().cpu().numpy()
        if len(pts) == 0:
            return False
        cfg = self.cfg
        for v in {id(v): v for v in state.keyframes + state.final_views}.values():
            z_pt, z_obs = depths_seen(v, pts)
            tol = cfg.depth_tolerance + cfg.depth_tolerance_rel * z_pt
            through = int(np.sum(z_obs > z_pt + tol))
            there = int(np.sum(np.abs(z_obs - z_pt) <= tol))
            seen = through + there
            if seen >= MIN_SEEN_POINTS and through >= cfg.appeared_over_map * seen:
                return True
        return False

    def _where_one_was_deleted(self, state: MapState, oid: int) -> bool:
        """Object ``oid``'s box overlaps the box of an object deleted so far in this run."""
        if not self.gone or oid not in state.objects:
            return False
        _, lo, hi, n = object_extents(state.gaussians, oid)
        if n == 0:
            return False
        for g in self.gone:
            if g.size is None or not np.all(np.isfinite(g.center)):
                continue
            half = np.asarray(g.size) / 2
            if box_gap(lo, hi, np.asarray(g.center) - half, np.asarray(g.center) + half) <= 0:
                return True
        return False

    def events(self, state: MapState) -> list[ChangeEvent]:
        """The run's events (disappeared / appeared / moved), merging moves; relabels moved
        objects with their old ids in ``state``."""
        born = self.born
        if self.merge:
            born = merge_fragments(state, born, self.cfg.fragment_distance, self.cfg.fragment_gap)
        new = collect_appearances(state.gaussians, state.objects, born, self.cfg, self.colours)
        return finalize_events(self.gone, new, state, self.cfg)
