"""The ``mock`` LLM: scripted replies, swapped in through the config alone."""

from __future__ import annotations

import json

import pytest
from scene_graph_scenes import registry_with_test_plugins, room_table

from gsg_core.config import load_run_config
from gsg_core.errors import ConfigError, LLMError
from gsg_core.graph.classify import classify_objects
from gsg_core.interfaces import ObjectLabels
from gsg_core.pipeline import build_one


@pytest.fixture(scope="module")
def reg():
    return registry_with_test_plugins(["x"])


def test_mock_through_config_overrides(reg):
    cfg = load_run_config(
        None, ["llm.type=mock", "llm.categories={table: Standalone, cup: Asset}"], registry=reg
    )
    llm = build_one(cfg, "llm", reg)
    table = room_table(with_categories=False)
    classify_objects(table, llm)
    assert table[1].category == "Standalone" and table[10].category == "Asset"
    assert table[13].category == "Ordinary"  # default
    kind, asked = llm.calls[0]
    assert kind == "classify" and {o.idx for o in asked} == set(table.ids())


def test_mock_from_a_replies_file(reg, tmp_path):
    replies = {
        "categories": {"sofa": "Asset"},
        "names": {"sofa": "couch"},
        "choices": {"the pillow on the sofa": [13, 14]},
        "parses": {"pillow on couch": {"target": "pillow", "anchor": "sofa"}},
    }
    p = tmp_path / "replies.json"
    p.write_text(json.dumps(replies))
    cfg = load_run_config(
        None, ["llm.type=mock", f"llm.replies_path={p}", "llm.default_category=null"], registry=reg
    )
    llm = build_one(cfg, "llm", reg)
    (c,) = llm.classify([ObjectLabels(3, ("sofa",))])
    assert (c.name, c.category) == ("couch", "Asset")
    with pytest.raises(LLMError, match="no scripted category"):
        llm.classify([ObjectLabels(5, ("gizmo",))])
    assert llm.choose_objects("The pillow on the sofa", [], 1) == [13]
    parsed = llm.parse_query("pillow on couch")
    assert (parsed.target, parsed.anchor, parsed.relation) == ("pillow", "sofa", "on")
    # unscripted queries go to the offline parser
    assert llm.parse_query("a cup on the desk").anchor == "desk"
    with pytest.raises(LLMError):
        llm.choose_objects("unscripted", [], 3)


def test_mock_rejects_bad_scripts(reg, tmp_path):
    with pytest.raises(ConfigError, match="unknown categories"):
        build_one(load_run_config(None, ["llm.type=mock", "llm.categories={a: Big}"],
                                  registry=reg), "llm", reg)  # fmt: skip
    bad = tmp_path / "bad.json"
    bad.write_text("{oops")
    with pytest.raises(ConfigError, match="bad.json"):
        build_one(load_run_config(None, ["llm.type=mock", f"llm.replies_path={bad}"],
                                  registry=reg), "llm", reg)  # fmt: skip
