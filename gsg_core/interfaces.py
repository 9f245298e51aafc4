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
        """Number of frames, or -1 for a live stream of unknown length (so call
        :func:`source_length`, not ``len()``, which rejects -1)."""
        ...

    @property
    def camera(self) -> Camera:
        """Intrinsics of the frames this source yields (after any resize)."""
        ...

    # Optional: ``live = True`` on a source whose frames arrive in real time from a device (a
    # camera), which the run cannot slow down; see :func:`source_is_live`.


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


CATEGORY_DEFINITIONS = {
    "Asset": "furniture on the floor that supports things or stores them (tables, cabinets, "
    "sofas, beds, shelves, counters), not small containers or decorations",
    "Ordinary": "everything else: movable things that usually stand on an asset",
    "Standalone": "hung from the ceiling or embedded in a wall, or freestanding and independent "
    "(stool, window, picture, door, floor lamp)",
}
"""One line per category, shared by the prompts, the docs and the rule table."""


@runtime_checkable
class LLMClassifier(Protocol):
    """Object categories (and, optionally, query answering) through an LLM or rules.

    ``classify`` is required. A plugin may also implement the optional methods of
    :class:`QueryParser` and :class:`ObjectChooser`; retrieval checks for them with ``isinstance``.
    """

    def classify(self, objects: Sequence[ObjectLabels]) -> list[ObjectClass]:
        """One ObjectClass per input object (same idx). Raises LLMError on a failure."""
        ...


@dataclass(frozen=True)
class ParsedQuery:
    """A retrieval query split into what is wanted and what it relates to.

    ``anchor`` is None for a query that names one object only ("the red cup").
    """

    target: str
    """The object wanted ("pillow" in "the pillow on the sofa")."""
    anchor: str | None = None
    """The object it relates to ("sofa"), or None."""
    relation: str | None = None
    """"on" (support: the anchor is the target's parent in the graph), "near", or None."""


@dataclass(frozen=True)
class ObjectSummary:
    """One object as the LLM sees it when it chooses objects for a query."""

    id: int
    label: str
    category: str
    parent: int | None
    """Id of the object it stands on (0 = the room), None for the room itself."""
    parent_label: str | None
    center: tuple[float, float, float]


@runtime_checkable
class QueryParser(Protocol):
    """Optional LLM ability: split a query into target and anchor (offline rules can do it)."""

    def parse_query(self, query: str) -> ParsedQuery:
        """Raises LLMError when the reply does not validate."""
        ...


@runtime_checkable
class ObjectChooser(Protocol):
    """Optional LLM ability (the paper's LLM retrieval): choose the objects a query means."""

    def choose_objects(self, query: str, objects: Sequence[ObjectSummary], top_k: int) -> list[int]:
        """Ids of the best objects for ``query``, best first, at most ``top_k``, all from
        ``objects``. Raises LLMError when it cannot (e.g. the offline ``rules`` plugin)."""
        ...


def source_length(source: object) -> int | None:
    """Frames of a frame source, or None for a live stream of unknown length.

    ``len()`` raises ValueError on a negative ``__len__``, which the protocol allows for live
    streams; this calls ``__len__`` itself."""
    n = type(source).__len__(source)  # type: ignore[attr-defined]
    return None if n < 0 else int(n)


def source_is_live(source: object) -> bool:
    """Whether a frame source streams in real time from a device: its optional ``live``
    attribute is True (a live camera). Datasets and recordings, read at the mapper's pace, are
    not live. ``mapping.frames: auto`` maps only keyframes of a live source."""
    return getattr(source, "live", False) is True


@runtime_checkable
class Viewer(Protocol):
    """A live viewer or logger: its ``@hookimpl`` methods implement any of the run-phase hooks
    (gsg_core.hookspecs); the run loop registers it for the length of a run, then closes it."""

    def close(self) -> None:
        """Flush and release what the viewer holds (a file, a connection)."""
