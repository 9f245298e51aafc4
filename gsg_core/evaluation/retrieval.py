"""Retrieval evaluation: R@1, R@2, R@3 per query kind, query type and mode (``gsg eval retrieval``).

Queries file: JSON lines ``{"query": str, "type": str, "kind": str, "targets": [id or label,
...]}``. ``kind`` is what the query asks for: ``descriptive`` ("the pillow on the sofa", "the
cup"), ``affordance`` ("something to sit on") or ``negation`` ("something to sit on other than a
stool"); a line without it is ``descriptive`` (:data:`DEFAULT_KIND`). ``type`` says whether it
names a support relation (``hierarchical``) or not (``simple``); without it, ``all``. A target
that is an integer is an object id; a string is a label (any object with that label counts). With
ground-truth objects (``--gt``, the ``instances/objects.json`` of a ``gsg synth`` scene) integer
targets are ground-truth ids, matched to map objects first (:func:`match_ground_truth`), since the
mapper numbers its objects itself.

A query scores a hit at k when one of its top-k objects is a target. Beside the modes the report
holds ``chance``: the expected R@k of a uniformly random ranking of the map's located objects
(:func:`chance_recall`, averaged over the same queries).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsg_core.errors import ConfigError, LLMError
from gsg_core.graph.retrieval import MODES, QueryMap, RetrievalConfig, retrieve
from gsg_core.ground_truth import SceneObject
from gsg_core.interfaces import Embedder, LLMClassifier
from gsg_core.io.replica import read_objects_json

log = logging.getLogger(__name__)

KS = (1, 2, 3)
KINDS = ("descriptive", "affordance", "negation")
"""The query kinds ``gsg synth`` writes (a queries file may name others; each is its own row)."""
DEFAULT_KIND = "descriptive"
"""Kind of a queries-file line without ``kind``."""


@dataclass(frozen=True)
class QuerySpec:
    """One line of a queries file."""

    query: str
    type: str
    targets: tuple[int | str, ...]
    line: int
    kind: str = DEFAULT_KIND


def load_queries(path: str | Path) -> list[QuerySpec]:
    """Read a JSON-lines queries file; ConfigError naming file and line for a bad line."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"queries file not found: {p}")
    out = []
    for n, raw in enumerate(p.read_text(encoding="utf-8").splitlines(), start=1):
        if not raw.strip():
            continue
        try:
            d = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{p}:{n}: not valid JSON: {exc.msg}") from None
        if not isinstance(d, dict) or not isinstance(d.get("query"), str):
            raise ConfigError(f'{p}:{n}: expected {{"query": str, "type": str, "targets": [...]}}')
        targets = d.get("targets")
        if not isinstance(targets, list) or not targets:
            raise ConfigError(f"{p}:{n}: 'targets' must be a non-empty list of ids or labels")
        for t in targets:
            if isinstance(t, bool) or not isinstance(t, (int, str)):
                raise ConfigError(f"{p}:{n}: target {t!r} is neither an id nor a label")
        kind = d.get("kind", DEFAULT_KIND)
        if not isinstance(kind, str) or not kind:
            raise ConfigError(f"{p}:{n}: 'kind' must be a non-empty string ({', '.join(KINDS)})")
        out.append(QuerySpec(d["query"], str(d.get("type", "all")), tuple(targets), n, kind))
    if not out:
        raise ConfigError(f"{p}: no queries")
    return out


def load_ground_truth(path: str | Path) -> dict[int, SceneObject]:
    """The objects of an ``instances/objects.json`` by id (:func:`read_objects_json`)."""
    return {o.id: o for o in read_objects_json(path)}


def match_ground_truth(
    gt: dict[int, SceneObject], qm: QueryMap, margin: float = 0.1
) -> dict[int, int]:
    """Ground-truth id -> map object id: the map object with the same label whose centre lies in
    the ground-truth box grown by ``margin`` (m), nearest to its centre. Unmatched ids are left
    out."""
    out = {}
    labels = np.array([lb.lower() for lb in qm.labels])
    for gid, g in gt.items():
        rows = np.nonzero(labels == g.label.lower())[0]
        if len(rows) == 0:
            continue
        c = qm.centers[rows]
        inside = np.all((c >= g.bbox_min - margin) & (c <= g.bbox_max + margin), axis=1)
        rows = rows[inside & np.all(np.isfinite(c), axis=1)]
        if len(rows):
            d = np.linalg.norm(qm.centers[rows] - g.center, axis=1)
            out[gid] = int(qm.ids[rows[int(np.argmin(d))]])
    return out


def target_ids(spec: QuerySpec, qm: QueryMap, gt_match: dict[int, int] | None) -> set[int]:
    """Map object ids that count as a hit for ``spec``."""
    ids: set[int] = set()
    for t in spec.targets:
        if isinstance(t, str):
            ids.update(
                int(i) for i, lb in zip(qm.ids, qm.labels, strict=True) if lb.lower() == t.lower()
            )
        elif gt_match is not None:
            if t in gt_match:
                ids.add(gt_match[t])
        elif t in qm.row:
            ids.add(int(t))
    return ids


def chance_recall(n_objects: int, n_targets: int, k: int) -> float:
    """Expected R@k of a uniformly random ranking: P(one of ``n_targets`` among ``n_objects`` is
    in the first ``k``) = 1 - C(n - t, k) / C(n, k)."""
    if n_objects <= 0 or n_targets <= 0:
        return 0.0
    t = min(n_targets, n_objects)
    return 1.0 - math.comb(n_objects - t, k) / math.comb(n_objects, k) if k <= n_objects else 1.0


def _recalls(hits: list[list[float]], ks: Sequence[int]) -> dict:
    """{"n", "R@k"...}: the mean of each query's hit (or hit probability) at k."""
    n = len(hits)
    out: dict = {"n": n}
    for k in ks:
        out[f"R@{k}"] = (sum(float(h[k - 1]) for h in hits) / n) if n else None
    return out


def _grouped(queries: Sequence[QuerySpec], hits: list[list[float]], ks: Sequence[int]) -> dict:
    """{"all", "by_kind", "by_type"} recalls of per-query ``hits``."""
    by_kind: dict[str, list] = {}
    by_type: dict[str, list] = {}
    for q, h in zip(queries, hits, strict=True):
        by_kind.setdefault(q.kind, []).append(h)
        by_type.setdefault(q.type, []).append(h)
    order = {k: i for i, k in enumerate(KINDS)}
    return {
        "all": _recalls(hits, ks),
        "by_kind": {
            k: _recalls(by_kind[k], ks)
            for k in sorted(by_kind, key=lambda k: (order.get(k, len(order)), k))
        },
        "by_type": {t: _recalls(v, ks) for t, v in sorted(by_type.items())},
    }


def evaluate_retrieval(
    qm: QueryMap,
    queries: Sequence[QuerySpec],
    modes: Sequence[str],
    embedder: Embedder | None = None,
    llm: LLMClassifier | None = None,
    cfg: RetrievalConfig | None = None,
    gt_match: dict[int, int] | None = None,
    ks: Sequence[int] = KS,
) -> dict:
    """R@k per mode, query kind and query type, per-mode latency (ms, excluding loading), and the
    chance level (``report["chance"]``, same layout as a mode's recalls)."""
    for m in modes:
        if m not in MODES:
            raise ConfigError(f"unknown retrieval mode {m!r}; modes: {', '.join(MODES)}")
    top = max(ks)
    targets = [target_ids(q, qm, gt_match) for q in queries]
    located = {int(i) for i in qm.ids[qm.located]}
    n_loc = len(located)
    chance = [[chance_recall(n_loc, len(t & located), k) for k in range(1, top + 1)]
              for t in targets]  # fmt: skip
    report: dict = {
        "n_queries": len(queries),
        "ks": list(ks),
        "located_objects": n_loc,
        "queries_without_target_in_map": sum(1 for t in targets if not t),
        "chance": _grouped(queries, chance, ks),
        "modes": {},
    }
    for mode in modes:
        all_hits, times, errors, first_error = [], [], 0, ""
        for q, want in zip(queries, targets, strict=True):
            try:
                res = retrieve(qm, q.query, mode, top, embedder, llm, cfg)  # type: ignore[arg-type]
                got = [h.id for h in res.hits]
                times.append(res.seconds)
            except LLMError as exc:
                errors += 1
                first_error = first_error or str(exc)
                got = []
            all_hits.append([float(any(i in want for i in got[:k])) for k in range(1, top + 1)])
        if errors == len(queries):
            report["modes"][mode] = {"unavailable": first_error}
            continue
        entry = {
            **_grouped(queries, all_hits, ks),
            "errors": errors,
            "latency_ms": {
                "mean": 1000 * float(np.mean(times)) if times else None,
                "max": 1000 * float(np.max(times)) if times else None,
            },
        }
        if errors:
            entry["first_error"] = first_error
        report["modes"][mode] = entry
    return report
