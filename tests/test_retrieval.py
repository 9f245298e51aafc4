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
    evaluate_retrieval,
    load_queries,
    match_ground_truth,
)
from gsg_core.graph.retrieval import (
    parse_query_rules,
    query_map_from_graph,
    read_query_map,
    retrieve,
)
from gsg_core.graph.scene_graph import GraphConfig, build_scene_graph
from gsg_core.ground_truth import SceneObject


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


def _ids(res):
    return [h.id for h in res.hits]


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
    assert d["parsed"] == {"target": "pillow", "anchor": "sofa", "relation": "on"}
    json.dumps(d)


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
                 '{"query": "b", "targets": [2]}\n')  # fmt: skip
    qs = load_queries(p)
    assert [(q.query, q.type, q.targets, q.line) for q in qs] == [
        ("a", "t", (1, "cup"), 1), ("b", "all", (2,), 3)]  # fmt: skip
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
