"""Change detection over one run: what disappeared (judged before each frame is mapped), what was
born, and the events both make at the end.

The run loop (gsg_core.run) uses one :class:`ChangeSession` in ``gsg update`` and in ``gsg run``
with ``update.detect_changes``; the two differ only in the options they pass:

- which objects are judged (``judge_ids``; an update judges the loaded map's objects unless
  ``update.judge_new_objects``);
- which new objects count as born (``born``): ``"after_first_id"`` — every object started during
  an update (ids from the loaded map's next id on) — or ``"over_map"`` — within one run, only an
  object started where the map already rendered a surface over at least ``appeared_over_map`` of
  its mask (it stands where the map saw something else; objects started on unmapped space are just
  first seen);
- whether new fragments of one object are merged before appearances are collected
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
    finalize_events,
)
from gsg_core.dynamic.fragments import merge_fragments
from gsg_core.graph.scene_graph import GraphConfig
from gsg_core.mapping.mapper import FrameReport, MapState
from gsg_core.rendering import Renderer
from gsg_core.types import Frame

BornRule = Literal["after_first_id", "over_map"]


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
        self.detector = ChangeDetector(cfg, renderer, graph_cfg, judge_ids=judge_ids)
        self.born_rule: BornRule = born
        self.first_new_id = first_new_id
        self.merge = merge_fragments
        self.gone: list[Disappearance] = []
        """Objects deleted so far (confirmed changed)."""
        self.born: dict[int, tuple[int, float]] = {}
        """New object id -> (frame index, timestamp) of its birth."""

    def before_frame(self, state: MapState, frame: Frame, pose: np.ndarray, rgb: torch.Tensor,
                     depth: torch.Tensor, graph: nx.DiGraph | None) -> None:  # fmt: skip
        """Judge the map's objects in this view (rgb [H,W,3] in [0,1], depth [H,W] metres, ``pose``
        [4,4] camera-to-world) and delete those confirmed changed from ``state`` and ``graph``."""
        if len(state.gaussians) == 0:
            return
        fc = self.detector.step(frame.index, frame.timestamp, frame.camera, pose, rgb, depth,
                                state, graph)  # fmt: skip
        self.gone += fc.deleted

    def after_frame(self, state: MapState, frame: Frame, report: FrameReport) -> None:
        """Note the objects born in the frame just mapped."""
        if self.born_rule == "over_map":
            for oid, frac in report.new_over_map.items():
                if frac >= self.cfg.appeared_over_map:
                    self.born.setdefault(oid, (frame.index, frame.timestamp))
            return
        for oid in state.objects.ids():
            if oid >= self.first_new_id and oid not in self.born:
                self.born[oid] = (frame.index, frame.timestamp)

    def events(self, state: MapState) -> list[ChangeEvent]:
        """The run's events (disappeared / appeared / moved), merging moves; relabels moved
        objects with their old ids in ``state``."""
        born = self.born
        if self.merge:
            born = merge_fragments(state, born, self.cfg.fragment_distance, self.cfg.fragment_gap)
        new = collect_appearances(state.gaussians, state.objects, born, self.cfg)
        return finalize_events(self.gone, new, state, self.cfg)
