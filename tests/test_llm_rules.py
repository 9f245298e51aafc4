"""The offline ``rules`` classifier: label table, word-level matching, config extensions."""

from __future__ import annotations

import pytest
from scene_graph_scenes import ROOM, registry_with_test_plugins, room_table

from gsg_core.config import load_run_config
from gsg_core.errors import ConfigError, LLMError
from gsg_core.graph.classify import MAX_LABELS, classify_objects, object_labels
from gsg_core.interfaces import LLMClassifier, ObjectChooser, ObjectLabels, QueryParser
from gsg_core.pipeline import build_one
from gsg_plugins.llm.rules import RulesClassifier, RulesConfig

SYNTHETIC = {
    "Asset": ["table", "desk", "cabinet", "sofa", "bed", "shelf", "counter"],
    "Ordinary": ["book", "cup", "bottle", "bowl", "laptop", "pillow", "plant", "box", "vase"],
    "Standalone": ["picture", "window", "door", "stool", "floor lamp"],
}


@pytest.fixture
def rules() -> RulesClassifier:
    return RulesClassifier(RulesConfig())


def test_synthetic_scene_labels(rules):
    for cat, labels in SYNTHETIC.items():
        for label in labels:
            assert rules.category(label) == cat, label


@pytest.mark.parametrize(
    "label, cat",
    [
        ("coffee table", "Asset"),
        ("Small wooden coffee-table", "Asset"),
        ("kitchen_counter", "Asset"),
        ("table lamp", "Ordinary"),
        ("floor lamp", "Standalone"),
        ("glass door", "Standalone"),
        ("wine glass", "Ordinary"),
        ("books", "Ordinary"),
        ("bookshelves", "Asset"),
        ("cups", "Ordinary"),
        ("framed picture!", "Standalone"),
        ("gizmo", "Ordinary"),
        ("", "Ordinary"),
    ],
)
def test_word_level_matching_and_default(rules, label, cat):
    assert rules.category(label) == cat


def test_config_extends_and_overrides_the_table():
    r = RulesClassifier(RulesConfig(extra={"Gizmo": "Asset", "stool": "Asset"},
                                    default_category="Standalone"))  # fmt: skip
    assert r.category("gizmo") == "Asset"
    assert r.category("big gizmo") == "Asset"
    assert r.category("stool") == "Asset"
    assert r.category("whatsit") == "Standalone"
    with pytest.raises(ConfigError, match="llm.extra"):
        RulesConfig(extra={"x": "Furniture"})


def test_first_known_label_decides_and_names(rules):
    out = rules.classify([ObjectLabels(4, ("gizmo", "sofa", "pillow")), ObjectLabels(9, ())])
    assert [(c.idx, c.name, c.category) for c in out] == [(4, "gizmo", "Asset"),
                                                          (9, "unknown", "Ordinary")]  # fmt: skip


def test_classify_objects_writes_back_with_at_most_ten_labels(rules):
    many = {10: {f"thing{i}": 4 for i in range(15)}}
    table = room_table(with_categories=False, extra_labels=many)
    inputs = object_labels(table)
    assert max(len(o.labels) for o in inputs) == MAX_LABELS
    assert inputs[[o.idx for o in inputs].index(10)].labels[0] == "cup"  # most frequent first
    classes = classify_objects(table, rules)
    assert len(classes) == len(ROOM)
    acc = sum(table[i].category == cat for i, (_, cat, _, _) in ROOM.items()) / len(ROOM)
    assert acc == 1.0
    assert table[13].name == "pillow"


def test_capabilities(rules):
    assert isinstance(rules, LLMClassifier) and isinstance(rules, QueryParser)
    p = rules.parse_query("the pillow on the sofa")
    assert (p.target, p.anchor, p.relation) == ("pillow", "sofa", "on")
    assert isinstance(rules, ObjectChooser)
    with pytest.raises(LLMError, match="hierarchical"):
        rules.choose_objects("the cup", [], 3)


def test_rules_is_the_default_and_configurable():
    reg = registry_with_test_plugins(["x"])
    cfg = load_run_config(None, ["llm.extra={gizmo: Standalone}"], registry=reg)
    assert cfg.llm.type == "rules"
    llm = build_one(cfg, "llm", reg)
    assert llm.category("gizmo") == "Standalone"
    with pytest.raises(ConfigError, match="default_category"):
        load_run_config(None, ["llm.default_category=Big"], registry=reg)


def test_classify_and_build_only_asks_for_unclassified_objects():
    from scene_graph_scenes import room_gaussians, true_on_edges

    from gsg_core.graph.classify import classify_and_build
    from gsg_core.graph.scene_graph import GraphConfig, on_edges
    from gsg_plugins.llm.mock import MockConfig, MockLLM

    table = room_table(with_categories=False)
    for i in (1, 2, 3, 4, 5):
        table[i].category = "Asset"
    mock = MockLLM(MockConfig(categories={"picture": "Standalone", "stool": "Standalone"}))
    g = classify_and_build(table, room_gaussians(), mock, GraphConfig())
    ((kind, asked),) = mock.calls
    assert {o.idx for o in asked} == set(ROOM) - {1, 2, 3, 4, 5}
    assert on_edges(g) == true_on_edges()


def test_rules_parse_affordance_and_negation_queries_for_retrieval(rules):
    """With the rules plugin as the parser, hierarchical retrieval splits the negation off first
    and expands the open request into the labels of its affordance."""
    from gsg_core.graph.retrieval import interpret_query

    it = interpret_query("Where is something to sit on other than a chair?", rules)
    assert it.parsed.target == "something to sit on" and it.parsed.anchor is None
    assert it.exclude == ("chair",) and it.affordances == ("sit",)
    assert "sofa" in it.candidates and "chair" not in it.candidates
    it = interpret_query("a book on the shelf that is not a picture book", rules)
    assert (it.parsed.target, it.parsed.anchor) == ("book", "shelf")
    assert it.exclude == ("picture book",) and it.candidates == ("book",)
    # every label an affordance names is in the category table (none falls to the default)
    from gsg_core.graph.affordances import AFFORDANCES
    from gsg_plugins.llm.rules import lookup

    unknown = {lb for a in AFFORDANCES for lb in a.labels if lookup(lb, rules.table) is None}
    assert unknown == set()
