"""Ground truth of a scene: :class:`SceneObject`, :class:`SupportRelation`,
:class:`SemanticPoints`, :class:`SceneChange`, :class:`RetrievalQuery` and
:class:`SceneGroundTruth` (what a source with ground truth, e.g. the synthetic one, returns from
``source.ground_truth()``), the support relations implied by the objects and the retrieval
queries about a scene (descriptive, affordance and negation). The files that hold it are in :mod:`gsg_core.io.replica`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gsg_core.errors import ShapeError
from gsg_core.graph.affordances import AFFORDANCES, affords
from gsg_core.interfaces import CATEGORIES

CHANGE_TYPES = ("disappear", "relocate", "appear")


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ShapeError(f"{what}: expected 3 finite numbers, got {v!r}")
    return a


@dataclass
class SceneObject:
    """One ground-truth object."""

    id: int
    """Object id as in the instance images (>= 1)."""
    label: str
    category: str
    """Asset | Ordinary | Standalone."""
    parent: int | None
    """Id of the asset it stands on (Ordinary objects), else None."""
    center: np.ndarray
    """[3] centre of the 3D box, metres, world."""
    bbox_min: np.ndarray
    """[3] axis-aligned box, world."""
    bbox_max: np.ndarray

    def __post_init__(self) -> None:
        where = f"object {self.id} ('{self.label}')"
        if self.category not in CATEGORIES:
            raise ShapeError(
                f"{where}: category must be one of {CATEGORIES}, got {self.category!r}"
            )
        self.center = _vec3(self.center, f"{where}: center")
        self.bbox_min = _vec3(self.bbox_min, f"{where}: bbox_min")
        self.bbox_max = _vec3(self.bbox_max, f"{where}: bbox_max")


@dataclass(frozen=True)
class SupportRelation:
    """``child`` stands on ``parent`` (the scene graph's ``on`` edge)."""

    child: int
    parent: int
    relation: str = "on"


@dataclass
class SemanticPoints:
    """A labelled surface point cloud for 3D semantic segmentation.

    points [M,3] float32, object_ids [M] int32 (0 = room), labels [M] int32 into class_names
    (class 0 = background).
    """

    points: np.ndarray
    object_ids: np.ndarray
    labels: np.ndarray
    class_names: list[str]

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float32)
        self.object_ids = np.asarray(self.object_ids, dtype=np.int32).reshape(-1)
        self.labels = np.asarray(self.labels, dtype=np.int32).reshape(-1)
        self.class_names = [str(c) for c in self.class_names]
        m = len(self.points)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ShapeError(
                f"semantic points: points must be [M,3], got {list(self.points.shape)}"
            )
        if len(self.object_ids) != m or len(self.labels) != m:
            raise ShapeError(
                f"semantic points: {m} points but {len(self.object_ids)} object ids and "
                f"{len(self.labels)} labels"
            )
        if m and (self.labels.min() < 0 or self.labels.max() >= len(self.class_names)):
            raise ShapeError(
                f"semantic points: labels must index class_names ({len(self.class_names)})"
            )


@dataclass
class SceneChange:
    """One true change between two visits of a scene."""

    type: Literal["disappear", "relocate", "appear"]
    object_id: int
    label: str
    before_center: np.ndarray | None
    """[3] where it was (None for appear)."""
    after_center: np.ndarray | None
    """[3] where it is now (None for disappear)."""

    def __post_init__(self) -> None:
        if self.type not in CHANGE_TYPES:
            raise ShapeError(
                f"change of object {self.object_id}: type must be one of {CHANGE_TYPES}, "
                f"got {self.type!r}"
            )
        if self.before_center is not None:
            self.before_center = _vec3(
                self.before_center, f"change of object {self.object_id}: before_center"
            )
        if self.after_center is not None:
            self.after_center = _vec3(
                self.after_center, f"change of object {self.object_id}: after_center"
            )


@dataclass
class RetrievalQuery:
    """A language query about the scene with the ids of the objects that answer it."""

    query: str
    type: Literal["hierarchical", "simple"]
    """hierarchical: it names a support relation ("on the sofa"); simple: it does not."""
    targets: list[int]
    kind: Literal["descriptive", "affordance", "negation"] = "descriptive"
    """What it asks for: a described object, a use ("something to sit on"), or either with an
    exclusion ("... other than a stool")."""


@dataclass
class SceneGroundTruth:
    """Everything known about one scene (one visit)."""

    objects: list[SceneObject]
    support: list[SupportRelation] = field(default_factory=list)
    semantic: SemanticPoints | None = None
    changes: list[SceneChange] = field(default_factory=list)

    def by_id(self) -> dict[int, SceneObject]:
        return {o.id: o for o in self.objects}

    def labels(self) -> dict[int, str]:
        return {o.id: o.label for o in self.objects}


def support_from_parents(objects: Iterable[SceneObject]) -> list[SupportRelation]:
    """The support relations implied by the objects' ``parent`` fields."""
    return [SupportRelation(o.id, o.parent) for o in objects if o.parent is not None]


# -- retrieval queries ----------------------------------------------------------------------------

_TEMPLATES = (
    "the {t} on the {a}",
    "a {t} on the {a}",
    "the {t} that is on the {a}",
    "{t} on top of the {a}",
)


def make_queries(gt: SceneGroundTruth) -> list[RetrievalQuery]:
    """Descriptive retrieval queries about a scene.

    hierarchical: "the <label> on the <parent label>" for every (label, parent label) pair of the
    Ordinary objects; the targets are all objects that match the pair.
    simple: "the <label>" for every label; the targets are all objects with it.
    """
    objs = gt.by_id()
    pairs: dict[tuple[str, str], list[int]] = {}
    for o in gt.objects:
        if o.parent is not None and o.parent in objs:
            pairs.setdefault((o.label, objs[o.parent].label), []).append(o.id)
    out = []
    for k, ((t, a), ids) in enumerate(sorted(pairs.items())):
        out.append(
            RetrievalQuery(
                _TEMPLATES[k % len(_TEMPLATES)].format(t=t, a=a), "hierarchical", sorted(ids)
            )
        )
    by_label: dict[str, list[int]] = {}
    for o in gt.objects:
        by_label.setdefault(o.label, []).append(o.id)
    for label, ids in sorted(by_label.items()):
        out.append(RetrievalQuery(f"the {label}", "simple", sorted(ids)))
    return out


_NEGATION_TEMPLATES = ("{q} other than {x}", "{q} that is not {x}", "{q} except {x}", "{q}, not {x}")


def _a(label: str) -> str:
    return f"{'an' if label[:1] in 'aeiou' else 'a'} {label}"


def make_language_queries(gt: SceneGroundTruth) -> list[RetrievalQuery]:
    """The three query kinds of the DynamicGSG evaluation about a scene.

    descriptive: :func:`make_queries`.
    affordance: one request of each affordance (:data:`gsg_core.graph.affordances.AFFORDANCES`,
    its requests taken in turn) that some object of the scene affords; the targets are all of
    them ("something to sit on" -> every sofa and stool).
    negation: for an affordance met by two or more labels, the request with each such label
    excluded ("something to sit on other than a stool" -> the sofas); for an asset label whose
    objects hold two or more labels, "something on the <asset> other than the <label>" for each
    of those labels (-> the other objects on such assets). Targets are never empty.
    """
    out = make_queries(gt)
    objs = gt.by_id()
    for n, aff in enumerate(AFFORDANCES):
        ids = sorted(o.id for o in gt.objects if affords(o.label, aff))
        if not ids:
            continue
        request = aff.requests[n % len(aff.requests)]
        out.append(RetrievalQuery(request, "simple", ids, "affordance"))
        labels = sorted({objs[i].label for i in ids})
        if len(labels) < 2:
            continue
        for m, x in enumerate(labels):
            q = _NEGATION_TEMPLATES[(n + m) % len(_NEGATION_TEMPLATES)].format(q=request, x=_a(x))
            rest = [i for i in ids if objs[i].label != x]
            out.append(RetrievalQuery(q, "simple", rest, "negation"))
    on: dict[str, list[SceneObject]] = {}
    for o in gt.objects:
        if o.parent is not None and o.parent in objs:
            on.setdefault(objs[o.parent].label, []).append(o)
    for m, (a, kids) in enumerate(sorted(on.items())):
        labels = sorted({o.label for o in kids})
        if len(labels) < 2:
            continue
        for j, x in enumerate(labels):
            q = _NEGATION_TEMPLATES[(m + j) % len(_NEGATION_TEMPLATES)].format(
                q=f"something on the {a}", x=f"the {x}"
            )
            rest = sorted(o.id for o in kids if o.label != x)
            out.append(RetrievalQuery(q, "hierarchical", rest, "negation"))
    return out
