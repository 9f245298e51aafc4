"""Language-guided object retrieval over a saved map: semantic, llm and hierarchical modes.

- semantic: cosine between the query's text embedding and each object's feature.
- llm: the LLM plugin gets the object list with the hierarchy and names the best objects
  (``ObjectChooser.choose_objects``).
- hierarchical: the query is read into a :class:`QueryIntent` (:func:`interpret_query`): a
  negation ("other than a chair", "except the cup", "not a stool") is split off first and names
  excluded objects; the rest is split into target and anchor ("the pillow on the sofa" -> pillow,
  sofa) by the LLM plugin's ``parse_query`` (the offline ``rules`` plugin uses
  :func:`parse_query_rules`); an open request ("something to sit on") is expanded into the labels
  of the affordances it asks for (:mod:`gsg_core.graph.affordances`: chair, sofa, stool, ...).
  An object's target score is its best cosine over the target phrase and those labels. Anchors
  are scored among the graph's parents (objects something stands on), the best ones kept (within
  ``anchor_margin`` of the best), and targets are scored among their children: score =
  s_target(child) + s_anchor(parent). The other objects follow, ranked by s_target alone.
  Excluded objects (label naming an excluded word, or a feature at least as close to an excluded
  word as to its own label and to the target) go after all others. A query with no support
  relation, or a graph without parents, is ranked by s_target alone.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import networkx as nx
import numpy as np

from gsg_core.errors import LLMError, MapFormatError, ShapeError
from gsg_core.graph.affordances import labels_for, match_affordances, normal_text
from gsg_core.graph.scene_graph import (
    ROOM_ID,
    GraphConfig,
    ObjectNode,
    RetrievalConfig,
    build_scene_graph,
    graph_from_dict,
    object_ids,
    parent,
)
from gsg_core.interfaces import (
    Embedder,
    LLMClassifier,
    ObjectChooser,
    ObjectSummary,
    ParsedQuery,
    QueryParser,
)

log = logging.getLogger(__name__)

MODES = ("semantic", "llm", "hierarchical")
Mode = Literal["semantic", "llm", "hierarchical"]


# ---------------------------------------------------------------------------------------------
# the map as retrieval sees it


@dataclass
class QueryMap:
    """Objects of a map with their features and the scene graph (rows sorted by id).

    ids [K] int64; centers, bbox_min, bbox_max [K,3] float64; features [K,D] float32 normalised.
    """

    ids: np.ndarray
    labels: list[str]
    categories: list[str | None]
    centers: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    features: np.ndarray
    graph: nx.DiGraph
    source: str = "<memory>"
    row: dict[int, int] = field(default_factory=dict, init=False)
    """object id -> row."""
    parents: np.ndarray = field(default=None, init=False)  # type: ignore[assignment]
    """[K] int64 parent id of each row (0 = the room)."""
    kids: dict[int, list[int]] = field(default_factory=dict, init=False)
    """parent id -> rows of its children."""
    located: np.ndarray = field(default=None, init=False)  # type: ignore[assignment]
    """[K] bool: the object has Gaussians (a finite centre). Only these are ever returned."""

    def __post_init__(self) -> None:
        k = len(self.ids)
        if self.features.ndim != 2 or self.features.shape[0] != k:
            raise ShapeError(f"{self.source}: features {self.features.shape} for {k} objects")
        norms = np.linalg.norm(self.features, axis=1, keepdims=True)
        self.features = (self.features / np.where(norms > 0, norms, 1.0)).astype(np.float32)
        self.row = {int(i): r for r, i in enumerate(self.ids)}
        self.located = np.all(np.isfinite(self.centers), axis=1).reshape(k)
        # parents [K]: parent id of each object (0 = room); children rows per parent id
        self.parents = np.array([parent(self.graph, int(i)) for i in self.ids], dtype=np.int64)
        self.kids = {}
        for r, p in enumerate(self.parents):
            self.kids.setdefault(int(p), []).append(r)

    def __len__(self) -> int:
        return len(self.ids)

    def label_of(self, obj_id: int | None) -> str | None:
        if obj_id is None:
            return None
        if obj_id == ROOM_ID:
            return str(self.graph.nodes[ROOM_ID].get("label", "room"))
        return self.labels[self.row[obj_id]]

    def summaries(self) -> list[ObjectSummary]:
        return [
            ObjectSummary(
                int(i),
                self.labels[r],
                self.categories[r] or "Ordinary",
                int(self.parents[r]),
                self.label_of(int(self.parents[r])),
                tuple(round(float(v), 3) for v in self.centers[r]),
            )
            for r, i in enumerate(self.ids)
            if self.located[r]
        ]


def query_map_from_graph(
    g: nx.DiGraph, features: dict[int, np.ndarray], source: str = "<memory>"
) -> QueryMap:
    """A QueryMap from a scene graph and object id -> [D] feature."""
    ids = object_ids(g)
    missing = [i for i in ids if i not in features]
    if missing:
        raise MapFormatError(f"{source}: no feature for objects {missing}")
    nodes = [ObjectNode.from_attrs(i, g.nodes[i]) for i in ids]
    dim = len(next(iter(features.values()))) if features else 0
    feats = np.stack([features[i] for i in ids]) if ids else np.zeros((0, dim), np.float32)
    return QueryMap(
        ids=np.array(ids, dtype=np.int64),
        labels=[n.label for n in nodes],
        categories=[n.category for n in nodes],
        centers=np.array([n.center for n in nodes]).reshape(-1, 3),
        bbox_min=np.array([n.bbox_min for n in nodes]).reshape(-1, 3),
        bbox_max=np.array([n.bbox_max for n in nodes]).reshape(-1, 3),
        features=np.asarray(feats, dtype=np.float32),
        graph=g,
        source=source,
    )


def read_query_map(
    map_dir: str | Path, graph_cfg: GraphConfig | None = None, llm: LLMClassifier | None = None
) -> QueryMap:
    """Load a saved map (``gsg_core.io.store.load_map``: format v1, checked) for querying.

    When the map holds no scene graph (``scene_graph.json`` is null) it is built here from the
    objects and Gaussians; objects without a category are then classified by ``llm`` first (when
    given; otherwise they count as Ordinary).
    """
    from gsg_core.io.store import GRAPH, load_map

    d = Path(map_dir)
    saved = load_map(d)
    if saved.graph is None:
        todo = [o for o in saved.objects if o.category is None]
        if todo and llm is not None:
            from gsg_core.graph.classify import classify_objects

            classify_objects(todo, llm)
        g = build_scene_graph(saved.objects, saved.gaussians, graph_cfg or GraphConfig())
    else:
        g = graph_from_dict(saved.graph, str(d / GRAPH))
        in_graph, in_table = set(object_ids(g)), set(saved.objects.ids())
        if in_graph != in_table:
            raise MapFormatError(
                f"map {d}: {GRAPH} and objects.json disagree: only in the graph "
                f"{sorted(in_graph - in_table)}, only in objects.json {sorted(in_table - in_graph)}"
            )
    features = {o.id: o.feature for o in saved.objects}
    return query_map_from_graph(g, features, str(d))


def load_query_config(
    map_dir: str | Path,
    config_path: str | Path | None,
    overrides: Sequence[str] = (),
    registry=None,
):
    """The run config for querying a map: ``config_path`` + ``overrides``, where the embedder
    section defaults to the one the map was built with (its manifest), so that query and object
    features live in the same space."""
    from gsg_core.config import load_run_config, read_yaml
    from gsg_core.io.store import read_manifest

    data = read_yaml(config_path) if config_path is not None else {}
    origin = str(config_path) if config_path is not None else "<defaults>"
    if "embedder" not in data:
        try:
            emb = read_manifest(map_dir).config.get("embedder")
        except MapFormatError:
            emb = None
        if isinstance(emb, dict) and isinstance(emb.get("type"), str):
            data["embedder"] = emb
            origin += f" + embedder of {Path(map_dir) / 'manifest.json'}"
    return load_run_config(None, overrides, registry, base=data, base_origin=origin)


# ---------------------------------------------------------------------------------------------
# the offline query parser

_LEAD = re.compile(
    r"^(?:please\s+)?(?:find|show(?: me)?|where(?: is|'s| are)?|locate|get(?: me)?|bring(?: me)?|"
    r"give me|grab|pick up|look for|search for|i (?:want|need|am looking for))\s+"
)
_DET = re.compile(r"^(?:the|a|an|some|that|this|my|one|any)\s+")
_TRAIL = re.compile(r"\s+(?:that|which|who)(?:\s+(?:is|are|was|sits|lies|stands))?$|\s+(?:is|are)$")
SUPPORT_WORDS = (
    "on top of",
    "sitting on",
    "lying on",
    "standing on",
    "resting on",
    "placed on",
    "put on",
    "on",
    "upon",
    "atop",
    "inside of",
    "inside",
    "in",
    "within",
)
NEAR_WORDS = ("next to", "close to", "beside", "near", "by")
_REL = re.compile(r"\s(" + "|".join(re.escape(w) for w in (*SUPPORT_WORDS, *NEAR_WORDS)) + r")\s")


def _phrase(s: str) -> str:
    s = s.strip(" ,.;:!?\"'")
    for _ in range(3):
        s = _DET.sub("", s)
    s = _TRAIL.sub("", s).strip()
    return s


def parse_query_rules(query: str) -> ParsedQuery:
    """Split "the pillow on the sofa" into target "pillow", anchor "sofa", relation "on".

    The first relation word splits the query (so "the book on the table in the kitchen" relates
    book to "table in the kitchen"); support words (on, on top of, in, inside, ...) give relation
    "on", nearness words (next to, beside, near) give "near". A query without one is all target.
    """
    s = " ".join(query.lower().replace("?", " ").replace("!", " ").split())
    s = _LEAD.sub("", s)
    m = _REL.search(f" {s} ")
    if m is not None:
        padded = f" {s} "
        target, anchor = _phrase(padded[: m.start()]), _phrase(padded[m.end() :])
        if target and anchor:
            rel = "on" if m.group(1) in SUPPORT_WORDS else "near"
            return ParsedQuery(target=target, anchor=anchor, relation=rel)
    return ParsedQuery(target=_phrase(s) or s.strip(), anchor=None, relation=None)


NEGATION_WORDS = (
    "other than",
    "except for",
    "except",
    "apart from",
    "besides",
    "rather than",
    "instead of",
    "but not",
    "that is not",
    "that isn't",
    "that's not",
    "which is not",
    "which isn't",
    "that are not",
    "not",
)
_NEG = re.compile(r"(?:\s*,\s*|\s+)(?:" + "|".join(re.escape(w) for w in NEGATION_WORDS) + r")\s+(.+)$")
_LIST_SEP = re.compile(r"\s*(?:,|\bor\b|\band\b|\bnor\b)\s*")
GENERIC_WORDS = frozenset(
    "something anything somewhere someplace place spot thing things object objects item items "
    "stuff surface piece way decoration one what where which".split()
)
"""Words that open a request for a use rather than a kind ("something to sit on", "a place to
sleep"); a target made of these words only names no kind at all."""


def split_negation(query: str) -> tuple[str, tuple[str, ...]]:
    """("something to sit on", ("chair",)) for "something to sit on other than a chair".

    The first negation word (:data:`NEGATION_WORDS`) with text before it splits the query; what
    follows it is a list of excluded objects ("a chair or a stool", "chairs and stools", articles
    dropped). A query without one comes back unchanged with no exclusions.
    """
    s = " ".join(query.lower().replace("?", " ").replace("!", " ").split()).rstrip(" .")
    m = _NEG.search(s)
    if m is None or not s[: m.start()].strip():
        return query, ()
    excluded = tuple(p for p in (_phrase(x) for x in _LIST_SEP.split(m.group(1))) if p)
    return (s[: m.start()], excluded) if excluded else (query, ())


@dataclass(frozen=True)
class QueryIntent:
    """A query as hierarchical retrieval reads it (:func:`interpret_query`)."""

    parsed: ParsedQuery
    """Target, anchor and relation of the query without its negation."""
    exclude: tuple[str, ...] = ()
    """Excluded objects ("chair" in "something to sit on other than a chair")."""
    affordances: tuple[str, ...] = ()
    """Names of the affordances an open request asks for ("sit")."""
    candidates: tuple[str, ...] = ()
    """Texts the target is scored against (an object's best cosine counts): the target phrase,
    unless it names no kind, and the labels of its affordances less the excluded ones. Empty:
    every object is as good a target."""


def _key(text: str) -> str:
    """Label key for exclusion: normalised words, simple plurals folded ("chairs" -> "chair")."""
    words = [w[:-1] if len(w) > 3 and w.endswith("s") and not w.endswith("ss") else w
             for w in normal_text(text).split()]  # fmt: skip
    return " ".join(words)


def _excluded_label(label: str, keys: Sequence[str]) -> bool:
    """Whether ``label`` is one of the excluded ``keys`` or a kind of one ("office chair")."""
    k = _key(label)
    return any(k == e or k.endswith(" " + e) for e in keys)


def interpret_query(
    query: str, llm: LLMClassifier | None = None, cfg: RetrievalConfig | None = None
) -> QueryIntent:
    """Negation, target/anchor split and affordances of ``query`` (module docstring)."""
    base, exclude = split_negation(query)
    parsed = parse_query(base, llm, cfg or RetrievalConfig())
    words = normal_text(parsed.target).split()
    open_request = bool(words) and words[0] in GENERIC_WORDS
    affs = match_affordances(parsed.target) if open_request else ()
    cands: list[str] = []
    if not (open_request and all(w in GENERIC_WORDS for w in words)):
        cands.append(parsed.target)
    keys = [_key(e) for e in exclude]
    cands += [lb for lb in labels_for(affs) if not _excluded_label(lb, keys)]
    return QueryIntent(parsed, exclude, tuple(a.name for a in affs), tuple(dict.fromkeys(cands)))


# ---------------------------------------------------------------------------------------------
# retrieval


@dataclass
class Hit:
    """One retrieved object."""

    id: int
    label: str
    category: str | None
    center: list[float]
    bbox_min: list[float]
    bbox_max: list[float]
    parent: int | None
    parent_label: str | None
    score: float
    via: str
    """How it was found: semantic | llm | hierarchical | fallback."""

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "label": self.label,
            "category": self.category,
            "center": self.center,
            "bbox": {"min": self.bbox_min, "max": self.bbox_max},
            "parent": self.parent,
            "parent_label": self.parent_label,
            "score": self.score,
            "via": self.via,
        }


@dataclass
class RetrievalResult:
    query: str
    mode: str
    hits: list[Hit]
    parsed: ParsedQuery | None = None
    note: str = ""
    """Why a fallback happened, if one did."""
    seconds: float = 0.0
    """Wall time of the query (text embedding + scoring, or the LLM call)."""
    intent: QueryIntent | None = None
    """How hierarchical retrieval read the query (exclusions, affordances); None otherwise."""

    def to_dict(self) -> dict:
        parsed = None
        if self.parsed is not None:
            parsed = {
                "target": self.parsed.target,
                "anchor": self.parsed.anchor,
                "relation": self.parsed.relation,
            }
            if self.intent is not None:
                parsed["exclude"] = list(self.intent.exclude)
                parsed["affordances"] = list(self.intent.affordances)
        return {
            "query": self.query,
            "mode": self.mode,
            "parsed": parsed,
            "note": self.note,
            "seconds": self.seconds,
            "results": [h.to_dict() for h in self.hits],
        }


def _hit(qm: QueryMap, r: int, score: float, via: str) -> Hit:
    p = int(qm.parents[r])
    return Hit(
        id=int(qm.ids[r]),
        label=qm.labels[r],
        category=qm.categories[r],
        center=[float(v) for v in qm.centers[r]],
        bbox_min=[float(v) for v in qm.bbox_min[r]],
        bbox_max=[float(v) for v in qm.bbox_max[r]],
        parent=p,
        parent_label=qm.label_of(p),
        score=float(score),
        via=via,
    )


def _embed(embedder: Embedder, texts: Sequence[str], qm: QueryMap) -> np.ndarray:
    """[len(texts), D] normalised text features; ShapeError if D differs from the map's."""
    t = np.asarray(embedder.embed_text(list(texts)), dtype=np.float32)
    if t.ndim != 2 or t.shape[0] != len(texts):
        raise ShapeError(f"embedder returned text features of shape {list(t.shape)}")
    if len(qm) and t.shape[1] != qm.features.shape[1]:
        raise ShapeError(
            f"the embedder's text features have {t.shape[1]} dims but the map's object features "
            f"({qm.source}) have {qm.features.shape[1]}: query with the embedder the map was built with"
        )
    n = np.linalg.norm(t, axis=1, keepdims=True)
    return t / np.where(n > 0, n, 1.0)


def semantic_scores(qm: QueryMap, text_feature: np.ndarray) -> np.ndarray:
    """[K] cosine of every object's feature with one [D] text feature."""
    return qm.features @ text_feature


def retrieve_semantic(qm: QueryMap, query: str, top_k: int, embedder: Embedder) -> list[Hit]:
    s = semantic_scores(qm, _embed(embedder, [query], qm)[0])
    ranked = _tiered(qm, s, np.zeros(len(qm), dtype=np.int64))
    return [_hit(qm, r, s[r], "semantic") for r in ranked[:top_k]]


def target_scores(
    qm: QueryMap, intent: QueryIntent, embedder: Embedder
) -> tuple[np.ndarray, np.ndarray]:
    """(s_target [K] float32, excluded [K] bool) of every object for ``intent``.

    s_target is the best cosine over ``intent.candidates`` (0 for all when there are none). An
    object is excluded when its label is (a kind of) an excluded word, or when its feature is at
    least as close to an excluded word as to its own label and to the target.
    """
    k = len(qm)
    if intent.candidates:
        s_t = (qm.features @ _embed(embedder, intent.candidates, qm).T).max(axis=1)
    else:
        s_t = np.zeros(k, dtype=np.float32)
    excluded = np.zeros(k, dtype=bool)
    if intent.exclude and k:
        s_x = (qm.features @ _embed(embedder, intent.exclude, qm).T).max(axis=1)
        names = sorted(set(qm.labels))
        own_feat = _embed(embedder, names, qm)
        col = {n: c for c, n in enumerate(names)}
        idx = np.array([col[lb] for lb in qm.labels])
        s_own = np.einsum("kd,kd->k", qm.features, own_feat[idx])
        keys = [_key(e) for e in intent.exclude]
        by_label = np.array([_excluded_label(lb, keys) for lb in qm.labels])
        excluded = by_label | (s_x >= np.maximum(s_own, s_t) - 1e-4)
    return s_t.astype(np.float32), excluded


def _tiered(qm: QueryMap, scores: np.ndarray, tiers: np.ndarray) -> list[int]:
    """Located rows by ascending tier, then descending score (ties: lower row first)."""
    rows = np.nonzero(qm.located)[0]
    order = np.lexsort((rows, -scores[rows], tiers[rows]))
    return [int(r) for r in rows[order]]


def _note(why: str, intent: QueryIntent) -> str:
    how = "semantic" if intent.candidates == (intent.parsed.target,) else "ranked by the target"
    if intent.affordances:
        how += f" (affordances {', '.join(intent.affordances)})"
    if intent.exclude:
        how += f", excluding {', '.join(intent.exclude)}"
    return f"{why}: {how}"


def retrieve_hierarchical(
    qm: QueryMap, intent: QueryIntent, top_k: int, embedder: Embedder, cfg: RetrievalConfig
) -> tuple[list[Hit], str]:
    """(hits, note): anchors among parents, then targets among their children (module doc)."""
    parsed = intent.parsed
    s_t, excluded = target_scores(qm, intent, embedder)
    last = excluded.astype(np.int64)
    if parsed.anchor is None or parsed.relation != "on":
        if parsed.relation is None:
            why = "no support relation in the query"
        else:
            why = f"relation '{parsed.relation}' is not a support relation"
            s_t = semantic_scores(qm, _embed(embedder, [f"{parsed.target} {parsed.anchor}"], qm)[0])
        hits = [_hit(qm, r, s_t[r], "fallback") for r in _tiered(qm, s_t, last)[:top_k]]
        return hits, _note(why, intent)
    s_a = semantic_scores(qm, _embed(embedder, [parsed.anchor], qm)[0])
    anchor_rows = [qm.row[p] for p in qm.kids if p != ROOM_ID and p in qm.row]
    if not anchor_rows:
        hits = [_hit(qm, r, s_t[r], "fallback") for r in _tiered(qm, s_t, last)[:top_k]]
        return hits, _note("the scene graph has no object with children", intent)
    best = max(s_a[r] for r in anchor_rows)
    if best < cfg.min_anchor_score:
        hits = [_hit(qm, r, s_t[r], "fallback") for r in _tiered(qm, s_t, last)[:top_k]]
        return hits, _note(f"no anchor scores above {cfg.min_anchor_score}", intent)
    kept = [r for r in anchor_rows if s_a[r] >= best - cfg.anchor_margin]
    child = np.zeros(len(qm), dtype=bool)
    child[[c for a in kept for c in qm.kids[int(qm.ids[a])]]] = True
    combined = s_t.copy()
    for c in np.nonzero(child)[0]:
        combined[c] = s_t[c] + s_a[qm.row[int(qm.parents[c])]]
    order = _tiered(qm, combined, 2 * last + ~child)
    hits = [_hit(qm, r, combined[r], "hierarchical" if child[r] else "fallback")
            for r in order[:top_k]]  # fmt: skip
    return hits, ""


def retrieve_llm(qm: QueryMap, query: str, top_k: int, llm: LLMClassifier | None) -> list[Hit]:
    if not isinstance(llm, ObjectChooser):
        raise LLMError(
            f"llm plugin {type(llm).__name__} cannot choose objects (--mode llm needs an LLM "
            "with choose_objects, e.g. llm.type=openai)"
        )
    ids = list(llm.choose_objects(query, qm.summaries(), top_k))
    unknown = [i for i in ids if i not in qm.row]
    if unknown:
        raise LLMError(f"llm plugin {type(llm).__name__} chose unknown object ids {unknown}")
    seen: list[int] = []
    for i in ids:
        if i not in seen:
            seen.append(i)
    return [_hit(qm, qm.row[i], 1.0 / (k + 1), "llm") for k, i in enumerate(seen[:top_k])]


def parse_query(query: str, llm: LLMClassifier | None, cfg: RetrievalConfig) -> ParsedQuery:
    """Target/anchor split by the LLM plugin (when it can and cfg says so), else by the rules."""
    if cfg.parser == "auto" and llm is not None and isinstance(llm, QueryParser):
        return llm.parse_query(query)
    return parse_query_rules(query)


def retrieve(
    qm: QueryMap,
    query: str,
    mode: Mode = "hierarchical",
    top_k: int = 3,
    embedder: Embedder | None = None,
    llm: LLMClassifier | None = None,
    cfg: RetrievalConfig | None = None,
) -> RetrievalResult:
    """Ranked objects for ``query``. ``embedder`` is needed by semantic/hierarchical, ``llm`` by
    llm (and by hierarchical for parsing, optional)."""
    cfg = cfg or RetrievalConfig()
    if mode not in MODES:
        raise ValueError(f"unknown retrieval mode {mode!r}; modes: {', '.join(MODES)}")
    if top_k < 1:
        raise ValueError(f"top_k must be at least 1, got {top_k}")
    t0 = time.perf_counter()
    parsed, note, intent = None, "", None
    if len(qm) == 0:
        hits: list[Hit] = []
        note = "the map has no objects"
    elif mode == "llm":
        hits = retrieve_llm(qm, query, top_k, llm)
    else:
        if embedder is None:
            raise ValueError(f"mode {mode} needs an embedder")
        if mode == "semantic":
            hits = retrieve_semantic(qm, query, top_k, embedder)
        else:
            intent = interpret_query(query, llm, cfg)
            parsed = intent.parsed
            hits, note = retrieve_hierarchical(qm, intent, top_k, embedder, cfg)
    return RetrievalResult(query, mode, hits, parsed, note, time.perf_counter() - t0, intent)
