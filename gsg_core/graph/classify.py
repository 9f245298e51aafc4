"""Object categories through the configured LLM classifier plugin (rules, mock, openai, ...).

Each object is sent with the labels it received, most frequent first, at most ten; the reply is
checked (one answer per object, a known category) and written back to the objects.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence

from gsg_core.errors import LLMError
from gsg_core.interfaces import CATEGORIES, LLMClassifier, ObjectClass, ObjectLabels

MAX_LABELS = 10


def top_labels(counts: Counter | dict, max_labels: int = MAX_LABELS) -> tuple[str, ...]:
    """The most frequent labels first (ties: first seen), at most ``max_labels``."""
    items = list(Counter(counts).items())
    order = sorted(range(len(items)), key=lambda i: (-items[i][1], i))
    return tuple(items[i][0] for i in order[:max_labels])


def object_labels(objects: Iterable, max_labels: int = MAX_LABELS) -> list[ObjectLabels]:
    """Classifier input for MapObjects (anything with ``id`` and ``label_counts``)."""
    out = []
    for obj in objects:
        labels = top_labels(obj.label_counts, max_labels) or ("unknown",)
        out.append(ObjectLabels(int(obj.id), labels))
    return out


def check_classes(inputs: Sequence[ObjectLabels], classes: Sequence[ObjectClass], who: str) -> None:
    """LLMError unless ``classes`` answers every input exactly once with a known category."""
    want = {o.idx for o in inputs}
    seen: set[int] = set()
    for c in classes:
        if c.idx not in want:
            raise LLMError(f"{who}: answered object {c.idx}, which was not asked about")
        if c.idx in seen:
            raise LLMError(f"{who}: answered object {c.idx} twice")
        if c.category not in CATEGORIES:
            raise LLMError(
                f"{who}: object {c.idx}: unknown category {c.category!r} "
                f"(expected {', '.join(CATEGORIES)})"
            )
        seen.add(c.idx)
    missing = sorted(want - seen)
    if missing:
        raise LLMError(f"{who}: no answer for objects {missing}")


def classify_objects(
    objects: Iterable, llm: LLMClassifier, max_labels: int = MAX_LABELS
) -> list[ObjectClass]:
    """Classify MapObjects (an ObjectTable iterates over them) and write ``category`` and
    ``name`` back onto each. Returns the classes, in the objects' order."""
    objs = list(objects)
    if not objs:
        return []
    inputs = object_labels(objs, max_labels)
    classes = list(llm.classify(inputs))
    check_classes(inputs, classes, f"llm plugin {type(llm).__name__}")
    by_idx = {c.idx: c for c in classes}
    for obj in objs:
        c = by_idx[int(obj.id)]
        obj.category = c.category
        obj.name = c.name or obj.label
    return [by_idx[int(o.id)] for o in objs]


def classify_and_build(table, gaussians, llm: LLMClassifier, cfg, reclassify: bool = False):
    """The scene graph of a map, ready for ``store.save_map(graph=graph_to_dict(...))``.

    Objects without a category (every object with ``reclassify``) are classified by ``llm``
    first; then :func:`gsg_core.graph.scene_graph.build_scene_graph` with ``cfg`` (a GraphConfig).
    """
    from gsg_core.graph.scene_graph import build_scene_graph

    todo = [o for o in table if reclassify or o.category is None]
    if todo:
        classify_objects(todo, llm)
    return build_scene_graph(table, gaussians, cfg)
