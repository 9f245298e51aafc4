"""Retrieval: the query parser, the three modes on a hand-built room, and recall evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scene_graph_scenes import (
    ROOM,
    ROOM_VOCAB,
    WordEmbedder,
    room_gaussians,
    room_table,
    save_room_map,
)

from gsg_core.errors import ConfigError, LLMError, ShapeError
from gsg_core.evaluation.retrieval import (
    QuerySpec,
    chance_recall,
    evaluate_retrieval,
    load_queries,
    match_ground_truth,
)
from gsg_core.graph.affordances import AFFORDANCES, match_affordances
from gsg_core.graph.retrieval import (
    interpret_query,
    parse_query_rules,
    query_map_from_graph,
    read_query_map,
    retrieve,
    split_negation,
)
from gsg_core.graph.scene_graph import GraphConfig, build_scene_graph
from gsg_core.ground_truth import SceneGroundTruth, SceneObject, make_language_queries
from gsg_core.io.replica import write_queries_jsonl


@pytest.fixture(scope="module")
def emb() -> WordEmbedder:
    return WordEmbedder(ROOM_VOCAB)


@pytest.fixture(scope="module")
def qmap(emb):
    table = room_table(embedder=emb)
    g = build_scene_graph(table, room_gaussians(), GraphConfig())
    return query_map_from_graph(g, {o.id: o.feature for o in table})


@pytest.mark.parametrize(
    "query, target, anchor, relation",
    [
        ("the pillow on the sofa", "pillow", "sofa", "on"),
        ("A pillow on the couch.", "pillow", "couch", "on"),
        ("Find the book lying on the side table", "book", "side table", "on"),
        ("where is the cup that is on the desk?", "cup", "desk", "on"),
        ("vase on top of the shelf", "vase", "shelf", "on"),
        ("the book in the shelf", "book", "shelf", "on"),
        ("the lamp next to the bed", "lamp", "bed", "near"),
        ("a red mug", "red mug", None, None),
        ("coffee table", "coffee table", None, None),
        ("the", "the", None, None),
    ],
)
def test_rule_parser(query, target, anchor, relation):
    p = parse_query_rules(query)
    assert (p.target, p.anchor, p.relation) == (target, anchor, relation)


@pytest.mark.parametrize(
    "query, base, exclude",
    [
        ("something to sit on other than a chair", "something to sit on", ("chair",)),
        ("Something to sit on, not a chair.", "something to sit on", ("chair",)),
        ("something on the table except for the cups and the bottle", "something on the table",
         ("cups", "bottle")),
        ("a seat that is not a stool or a bench", "a seat", ("stool", "bench")),
        ("anything apart from the laptop", "anything", ("laptop",)),
        ("the pillow on the sofa", "the pillow on the sofa", ()),
        ("the notebook", "the notebook", ()),  # "not" inside a word
        ("not a chair", "not a chair", ()),  # nothing before the negation
    ],
)  # fmt: skip
def test_split_negation(query, base, exclude):
    assert split_negation(query) == (base, exclude)


def test_interpret_affordance_and_negation_queries():
    it = interpret_query("find something to sit on other than a chair")
    assert it.affordances == ("sit",) and it.exclude == ("chair",)
    assert it.parsed.target == "something to sit on" and it.parsed.anchor is None
    assert {"sofa", "stool", "bench", "couch"} <= set(it.candidates)
    assert not {"chair", "office chair"} & set(it.candidates)  # kinds of chair go too
    # the narrower "lock" hides "open": keys open doors and cabinets, not windows or boxes
    it = interpret_query("something I can open with my keys")
    assert it.affordances == ("lock",) and "window" not in it.candidates
    assert "door" in it.candidates and "cabinet" in it.candidates
    # a generic target with an anchor: no kind, no affordance, anchor and exclusion kept
    it = interpret_query("something on the table, not the cup")
    assert (it.parsed.target, it.parsed.anchor, it.parsed.relation) == ("something", "table", "on")
    assert it.candidates == () and it.exclude == ("cup",)
    # a named kind is not expanded even when a word of it matches an affordance
    it = interpret_query("the reading lamp")
    assert it.affordances == () and it.candidates == ("reading lamp",)


def test_every_affordance_request_asks_for_its_affordance():
    for a in AFFORDANCES:
        assert a.labels and a.requests, a.name
        for r in a.requests:
            assert a.name in [b.name for b in match_affordances(r)], (a.name, r)
            it = interpret_query(r)
            assert it.parsed.anchor is None and a.name in it.affordances, (a.name, r)


def _ids(res):
    return [h.id for h in res.hits]


def test_affordance_and_negation_retrieval(qmap, emb):
    n = len(ROOM)
    # semantic sees the words "something" and "sit" only: every object ties
    sem = retrieve(qmap, "something to sit on", "semantic", n, emb)
    assert len({round(h.score, 6) for h in sem.hits}) == 1
    res = retrieve(qmap, "something to sit on", "hierarchical", n, emb)
    assert set(_ids(res)[:2]) == {3, 7} and "affordances sit" in res.note
    res = retrieve(qmap, "something to sit on other than a sofa", "hierarchical", n, emb)
    assert _ids(res)[0] == 7 and _ids(res)[-1] == 3
    # on the table: the book; both cups (on the table and on the floor) go last
    res = retrieve(qmap, "something on the table, not the cup", "hierarchical", n, emb)
    assert _ids(res)[0] == 11 and res.hits[0].via == "hierarchical"
    assert set(_ids(res)[-2:]) == {10, 16}
    res = retrieve(qmap, "anything except the cups and the bottle", "hierarchical", n, emb)
    assert set(_ids(res)[-3:]) == {10, 16, 18} and len(res.hits) == n
    assert "excluding cups, bottle" in res.note


def test_an_object_that_looks_like_the_excluded_one_is_excluded(qmap, emb):
    """The cup on the table labelled "mug" (feature still of "cup"): its feature is closer to the
    excluded word than to its own label, so it goes last although its label differs."""
    from gsg_core.graph.retrieval import QueryMap

    labels = ["mug" if i == 10 else lb for i, lb in zip(qmap.ids, qmap.labels, strict=True)]
    qm = QueryMap(qmap.ids, labels, qmap.categories, qmap.centers, qmap.bbox_min,
                  qmap.bbox_max, qmap.features, qmap.graph)  # fmt: skip
    res = retrieve(qm, "something on the table except the cup", "hierarchical", len(ROOM), emb)
    assert _ids(res)[0] == 11 and set(_ids(res)[-2:]) == {10, 16}


def test_the_llm_parser_gets_the_query_without_its_negation(qmap, emb):
    from gsg_plugins.llm.mock import MockConfig, MockLLM

    mock = MockLLM(MockConfig(parses={"something to sit on": {"target": "something to sit on"}}))
    res = retrieve(qmap, "something to sit on other than a sofa", "hierarchical", 2, emb, mock)
    assert ("parse_query", "something to sit on") in mock.calls and _ids(res)[0] == 7


def test_hierarchical_picks_the_pillow_on_the_sofa(qmap, emb):
    res = retrieve(qmap, "the pillow on the sofa", "hierarchical", 3, emb)
    assert _ids(res)[0] == 13 and res.note == ""
    assert res.hits[0].parent == 3 and res.hits[0].parent_label == "sofa"
    res = retrieve(qmap, "a pillow on the bed", "hierarchical", 3, emb)
    assert _ids(res)[0] == 14
    # the cup on the table, not the one on the floor; the top-k is filled up after the children
    res = retrieve(qmap, "the cup on the table", "hierarchical", 3, emb)
    assert _ids(res)[0] == 10 and _ids(res)[1] in (11, 16) and len(res.hits) == 3
    assert [h.via for h in res.hits][:2] == ["hierarchical", "hierarchical"]


def test_semantic_cannot_tell_the_pillows_apart(qmap, emb):
    res = retrieve(qmap, "the pillow on the sofa", "semantic", 3, emb)
    # query = pillow + sofa: both pillows and the sofa score the same cosine
    assert set(_ids(res)) == {3, 13, 14}
    assert len({round(h.score, 6) for h in res.hits}) == 1
    res = retrieve(qmap, "laptop", "semantic", 1, emb)
    assert _ids(res) == [12] and res.hits[0].score == pytest.approx(1.0)


def test_hierarchical_falls_back_to_semantic(qmap, emb):
    res = retrieve(qmap, "the vase", "hierarchical", 2, emb)
    assert _ids(res)[0] == 15 and "no support relation" in res.note
    res = retrieve(qmap, "the bottle next to the stool", "hierarchical", 2, emb)
    assert "'near' is not a support relation" in res.note and set(_ids(res)) == {7, 18}


def test_result_fields(qmap, emb):
    d = retrieve(qmap, "the pillow on the sofa", "hierarchical", 1, emb).to_dict()
    (hit,) = d["results"]
    assert set(hit) >= {"id", "label", "category", "center", "bbox", "parent", "score"}
    assert hit["bbox"]["min"][2] == pytest.approx(qmap.bbox_min[qmap.row[13]][2])
    assert d["parsed"] == {"target": "pillow", "anchor": "sofa", "relation": "on", "exclude": [],
                           "affordances": []}  # fmt: skip
    json.dumps(d)
    d = retrieve(qmap, "something to sit on except the sofa", "hierarchical", 1, emb).to_dict()
    assert d["parsed"]["exclude"] == ["sofa"] and d["parsed"]["affordances"] == ["sit"]
    assert retrieve(qmap, "laptop", "semantic", 1, emb).to_dict()["parsed"] is None


def test_llm_mode(qmap):
    from gsg_plugins.llm.mock import MockConfig, MockLLM
    from gsg_plugins.llm.rules import RulesClassifier, RulesConfig

    mock = MockLLM(MockConfig(choices={"the pillow on the sofa": [13, 14, 13]}))
    res = retrieve(qmap, "the pillow on the sofa", "llm", 3, llm=mock)
    assert _ids(res) == [13, 14] and res.hits[0].score > res.hits[1].score
    _, (_, objs, _) = mock.calls[0]
    assert {o.id for o in objs} == set(ROOM) and objs[[o.id for o in objs].index(13)].parent == 3
    bad = MockLLM(MockConfig(choices={"x": [999]}))
    with pytest.raises(LLMError, match="unknown object ids"):
        retrieve(qmap, "x", "llm", 3, llm=bad)
    with pytest.raises(LLMError, match="cannot choose"):
        retrieve(qmap, "x", "llm", 3, llm=RulesClassifier(RulesConfig()))


def test_the_llm_parser_is_used_when_there_is_one(qmap, emb):
    from gsg_plugins.llm.mock import MockConfig, MockLLM

    mock = MockLLM(MockConfig(parses={"my pillow": {"target": "pillow", "anchor": "bed"}}))
    assert _ids(retrieve(qmap, "my pillow", "hierarchical", 1, emb, mock))[0] == 14
    from gsg_core.graph.scene_graph import RetrievalConfig

    rules_only = RetrievalConfig(parser="rules")
    res = retrieve(qmap, "my pillow", "hierarchical", 1, emb, mock, rules_only)
    assert "no support relation" in res.note


def test_dimension_mismatch_is_named(qmap):
    with pytest.raises(ShapeError, match="embedder the map was built with"):
        retrieve(qmap, "cup", "semantic", 1, WordEmbedder(["a", "b"]))


def test_read_map_from_disk_with_and_without_graph(tmp_path, emb, qmap):
    m1 = read_query_map(save_room_map(tmp_path / "m1"))
    assert np.array_equal(m1.parents, qmap.parents)
    assert _ids(retrieve(m1, "the pillow on the sofa", "hierarchical", 1, emb)) == [13]
    # no graph and no categories: the graph is built on load, categories by the classifier
    from gsg_plugins.llm.rules import RulesClassifier, RulesConfig

    table = room_table(embedder=emb, with_categories=False)
    m2 = read_query_map(save_room_map(tmp_path / "m2", with_graph=False, table=table),
                        llm=RulesClassifier(RulesConfig()))  # fmt: skip
    assert np.array_equal(m2.parents, qmap.parents)
    assert m2.categories == qmap.categories


def test_with_the_label_text_embedder():
    from gsg_core.registry import default_registry

    reg = default_registry()
    if "label_text" not in reg.names("embedder"):
        pytest.skip("label_text embedder not installed")
    lt = reg.create("embedder", "label_text", reg.get("embedder", "label_text").config_cls())
    table = room_table(embedder=lt)
    g = build_scene_graph(table, room_gaussians(), GraphConfig())
    qm = query_map_from_graph(g, {o.id: o.feature for o in table})
    assert _ids(retrieve(qm, "the pillow on the sofa", "hierarchical", 1, lt)) == [13]
    assert _ids(retrieve(qm, "the pillow on the bed", "hierarchical", 1, lt)) == [14]
    assert _ids(retrieve(qm, "a cup on the table", "hierarchical", 1, lt)) == [10]


# ---------------------------------------------------------------------------------------------
# evaluation


def _gt(offset: int = 100) -> dict[int, SceneObject]:
    """Ground truth of the room with ids shifted (the mapper numbers objects itself)."""
    out = {}
    for oid, (label, cat, parts, p) in ROOM.items():
        lo = np.min([a for a, _ in parts], axis=0)
        hi = np.max([b for _, b in parts], axis=0)
        out[oid + offset] = SceneObject(oid + offset, label, cat, p + offset if p else None,
                                        (lo + hi) / 2, lo, hi)  # fmt: skip
    return out


def test_ground_truth_matching(qmap):
    m = match_ground_truth(_gt(), qmap)
    assert m == {oid + 100: oid for oid in ROOM}


def test_recall_per_mode_and_type(qmap, emb):
    gt_match = match_ground_truth(_gt(), qmap)
    queries = [
        QuerySpec("the pillow on the sofa", "hierarchical", (113,), 1),
        QuerySpec("the pillow on the bed", "hierarchical", (114,), 2),
        QuerySpec("the cup on the table", "hierarchical", (110,), 3),
        QuerySpec("the laptop on the desk", "hierarchical", (112,), 4),
        QuerySpec("vase", "single", ("vase",), 5),
    ]
    rep = evaluate_retrieval(qmap, queries, ["hierarchical", "semantic", "llm"], emb, None,
                             gt_match=gt_match)  # fmt: skip
    h = rep["modes"]["hierarchical"]
    assert h["all"] == {"n": 5, "R@1": 1.0, "R@2": 1.0, "R@3": 1.0}
    assert h["by_type"]["single"]["R@1"] == 1.0 and h["errors"] == 0
    s = rep["modes"]["semantic"]
    # semantic ranks ties by row: sofa(3) before pillows; table(1) before cups; desk(2) first
    ref = [[], [], [], [], [True]]
    for q in queries[:4]:
        got = [x.id for x in retrieve(qmap, q.query, "semantic", 3, emb).hits]
        ref[q.line - 1] = [gt_match[q.targets[0]] in got[:k] for k in (1, 2, 3)]
    assert s["by_type"]["hierarchical"]["R@1"] == pytest.approx(np.mean([r[0] for r in ref[:4]]))
    assert s["by_type"]["hierarchical"]["R@1"] < 1.0
    assert "unavailable" in rep["modes"]["llm"]
    assert h["latency_ms"]["max"] < 1000


def test_load_queries(tmp_path):
    p = tmp_path / "q.jsonl"
    p.write_text('{"query": "a", "type": "t", "targets": [1, "cup"]}\n\n'
                 '{"query": "b", "targets": [2], "kind": "negation"}\n')  # fmt: skip
    qs = load_queries(p)
    assert [(q.query, q.type, q.targets, q.line, q.kind) for q in qs] == [
        ("a", "t", (1, "cup"), 1, "descriptive"), ("b", "all", (2,), 3, "negation")]  # fmt: skip
    p.write_text('{"query": "a", "targets": [1], "kind": 3}\n')
    with pytest.raises(ConfigError, match=r"q.jsonl:1: 'kind'"):
        load_queries(p)
    p.write_text('{"query": "a", "targets": []}\n')
    with pytest.raises(ConfigError, match=r"q.jsonl:1: 'targets'"):
        load_queries(p)
    p.write_text('{"query": "a", "targets": [1]}\n{oops\n')
    with pytest.raises(ConfigError, match=r"q.jsonl:2: not valid JSON"):
        load_queries(p)


def test_objects_without_gaussians_are_never_returned(emb):
    table = room_table(embedder=emb)
    gauss = room_gaussians()
    g = build_scene_graph(table, gauss.select(gauss.object_ids != 13), GraphConfig())
    qm = query_map_from_graph(g, {o.id: o.feature for o in table})
    assert not qm.located[qm.row[13]] and qm.located.sum() == len(ROOM) - 1
    for mode in ("semantic", "hierarchical"):
        hits = retrieve(qm, "the pillow on the sofa", mode, len(ROOM), emb).hits
        assert 13 not in [h.id for h in hits] and len(hits) == len(ROOM) - 1
    assert 13 not in {o.id for o in qm.summaries()}


def _hit_prob(n: int, t: int, k: int) -> float:
    """P(a random order of n objects puts one of t targets in the first k), step by step."""
    miss = 1.0
    for j in range(k):
        miss *= (n - t - j) / (n - j) if n - t - j > 0 else 0.0
    return 1.0 - miss


def test_chance_recall():
    for n, t, k in [(16, 1, 1), (16, 2, 2), (16, 2, 3), (5, 4, 2), (3, 1, 3), (10, 0, 2)]:
        assert chance_recall(n, t, k) == pytest.approx(_hit_prob(n, t, k) if t else 0.0)
    assert chance_recall(2, 1, 3) == 1.0 and chance_recall(0, 1, 1) == 0.0


def test_recall_per_kind_by_hand(qmap, emb):
    queries = [
        QuerySpec("the pillow on the sofa", "hierarchical", (13,), 1),  # kind defaults
        QuerySpec("something to sit on", "simple", (3, 7), 2, "affordance"),
        QuerySpec("something to rest my head on", "simple", (13, 14), 3, "affordance"),
        QuerySpec("something I can cook with", "simple", (10,), 4, "affordance"),  # no stove
        QuerySpec("something to sit on other than a sofa", "simple", (7,), 5, "negation"),
        QuerySpec("something on the desk except the cup", "hierarchical", (12,), 6, "negation"),
    ]
    rep = evaluate_retrieval(qmap, queries, ["hierarchical", "semantic"], emb)
    h = rep["modes"]["hierarchical"]
    assert list(h["by_kind"]) == ["descriptive", "affordance", "negation"]
    assert h["by_kind"]["descriptive"] == {"n": 1, "R@1": 1.0, "R@2": 1.0, "R@3": 1.0}
    # sit and head are found first; "cook" has no candidate label in the room: all objects tie
    # and the first rows (table, desk, sofa) hold no cup
    assert h["by_kind"]["affordance"] == {"n": 3, "R@1": 2 / 3, "R@2": 2 / 3, "R@3": 2 / 3}
    assert h["by_kind"]["negation"] == {"n": 2, "R@1": 1.0, "R@2": 1.0, "R@3": 1.0}
    assert h["by_type"]["simple"]["n"] == 4 and h["all"]["R@1"] == pytest.approx(5 / 6)
    # semantic on "something to sit on": all tie, rows table, desk, sofa -> the sofa at 3
    s = rep["modes"]["semantic"]["by_kind"]["affordance"]
    assert s["R@1"] < h["by_kind"]["affordance"]["R@1"]
    n = len(ROOM)
    assert rep["located_objects"] == n
    c = rep["chance"]["by_kind"]
    for k in (1, 2, 3):
        want = np.mean([_hit_prob(n, 2, k), _hit_prob(n, 2, k), _hit_prob(n, 1, k)])
        assert c["affordance"][f"R@{k}"] == pytest.approx(want)
        assert c["descriptive"][f"R@{k}"] == pytest.approx(k / n)
    assert rep["chance"]["all"]["n"] == 6


def test_generated_queries_of_the_three_kinds(qmap, emb, tmp_path):
    gt = SceneGroundTruth(list(_gt(0).values()))
    qs = make_language_queries(gt)
    made = {(q.query, q.kind): q.targets for q in qs}
    assert made[("the pillow on the sofa", "descriptive")] == [13]
    assert made[("something to sit on", "affordance")] == [3, 7]
    assert made[("something to rest my head on", "affordance")] == [13, 14]
    negs = {q.query: q.targets for q in qs if q.kind == "negation"}
    assert any("sit on" in q and "sofa" in q and t == [7] for q, t in negs.items())
    assert any(q.startswith("something on the table") and "cup" in q and t == [11]
               for q, t in negs.items())  # fmt: skip
    assert all(q.targets for q in qs)
    # through the file gsg synth writes, scored on the oracle map of the same room
    write_queries_jsonl(tmp_path / "q.jsonl", qs)
    back = load_queries(tmp_path / "q.jsonl")
    assert [q.kind for q in back] == [q.kind for q in qs]
    rep = evaluate_retrieval(qmap, back, ["hierarchical", "semantic"], emb,
                             gt_match={i: i for i in ROOM})  # fmt: skip
    h, s = rep["modes"]["hierarchical"]["by_kind"], rep["modes"]["semantic"]["by_kind"]
    for kind in ("descriptive", "affordance", "negation"):
        assert h[kind]["R@1"] == 1.0, kind
        assert h[kind]["R@1"] > rep["chance"]["by_kind"][kind]["R@1"]
    assert s["affordance"]["R@1"] < 0.5 and s["negation"]["R@1"] < 0.5
