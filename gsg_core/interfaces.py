"""Interfaces of the swappable components. A plugin's factory returns an object of one of these.

They are Protocols: a plugin need not inherit from anything, only provide the methods.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from gsg_core.types import Camera, Detection, Frame


@runtime_checkable
class FrameSource(Protocol):
    """A posed (or unposed) RGB-D stream."""

    def __iter__(self) -> Iterator[Frame]:
        """Yield frames in order. Raises SourceError naming the file/frame on bad input."""
        ...

    def __len__(self) -> int:
        """Number of frames, or -1 for a live stream of unknown length."""
        ...

    @property
    def camera(self) -> Camera:
        """Intrinsics of the frames this source yields (after any resize)."""
        ...


@runtime_checkable
class Detector(Protocol):
    """Boxes and labels (and masks, for detectors that have them) for one frame."""

    def detect(self, frame: Frame) -> list[Detection]: ...


@runtime_checkable
class Segmenter(Protocol):
    """Masks for detections from their boxes."""

    def segment(self, frame: Frame, detections: list[Detection]) -> list[Detection]: ...


@runtime_checkable
class Embedder(Protocol):
    """Image features per detection and text features for queries, L2-normalised, [D]."""

    dim: int

    def embed_detections(self, frame: Frame, detections: list[Detection]) -> list[Detection]:
        """Fill ``feature`` of every detection."""
        ...

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """[len(texts), dim] float32 normalised text features."""
        ...


@dataclass(frozen=True)
class ObjectLabels:
    """Input to the classifier: one object and the labels it received (at most ten)."""

    idx: int
    labels: tuple[str, ...]


@dataclass(frozen=True)
class ObjectClass:
    """Classifier output for one object."""

    idx: int
    name: str
    category: str  # "Asset" | "Ordinary" | "Standalone"


CATEGORIES = ("Asset", "Ordinary", "Standalone")


@runtime_checkable
class LLMClassifier(Protocol):
    """Object categories (and, optionally, query answering) through an LLM or rules."""

    def classify(self, objects: Sequence[ObjectLabels]) -> list[ObjectClass]: ...
