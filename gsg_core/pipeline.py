"""Build the components of a run from a resolved RunConfig, through the plugin registry only."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from gsg_core.config import RunConfig
from gsg_core.interfaces import Detector, Embedder, FrameSource, LLMClassifier, Segmenter, Viewer
from gsg_core.registry import Registry, default_registry
from gsg_core.rendering import Renderer
from gsg_core.types import Detection, Frame


@dataclass
class Perception:
    """detector -> segmenter -> embedder, as configured."""

    detector: Detector
    segmenter: Segmenter
    embedder: Embedder

    def __call__(self, frame: Frame) -> list[Detection]:
        dets = self.detector.detect(frame)
        if dets:
            dets = self.segmenter.segment(frame, dets)
            dets = self.embedder.embed_detections(frame, dets)
        return dets


@dataclass
class Components:
    """The plugins of one run, each checked against its kind's Protocol by ``Registry.create``."""

    source: FrameSource | None
    """None when built with ``source=False``."""
    perception: Perception
    renderer: Renderer
    llm: LLMClassifier
    viewer: Viewer
    """Registered for the run-phase hooks while a run lasts (``none``: a viewer that does nothing)."""


def build(
    config: RunConfig, registry: Registry | None = None, *, source: bool = True
) -> Components:
    """Instantiate every plugin of ``config`` (``source=False`` skips the frame source)."""
    reg = registry or default_registry()

    def make(section: str) -> Any:
        comp = getattr(config, section)
        return reg.create(section, comp.type, comp.options)

    perception = Perception(make("detector"), make("segmenter"), make("embedder"))
    return Components(
        source=make("source") if source else None,
        perception=perception,
        renderer=make("renderer"),
        llm=make("llm"),
        viewer=make("viewer"),
    )


def build_one(config: RunConfig, section: str, registry: Registry | None = None) -> Any:
    """Instantiate one plugin section (e.g. just the embedder for a query)."""
    reg = registry or default_registry()
    comp = getattr(config, section)
    return reg.create(section, comp.type, comp.options)
