"""LLM plugin ``mock``: scripted answers from the config, for tests and demos.

Answers come from the config's tables, or from a JSON file of the same shape::

    {"categories": {"sofa": "Asset", ...},
     "names": {"couch": "sofa"},
     "choices": {"the pillow on the sofa": [12, 3]},
     "parses": {"the pillow on the sofa": {"target": "pillow", "anchor": "sofa", "relation": "on"}}}

The config's own entries win over the file's. Every call is recorded in ``calls`` (what was
asked), so a test can check what the core sent.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from gsg_core.errors import ConfigError, LLMError
from gsg_core.interfaces import CATEGORIES, ObjectClass, ObjectLabels, ObjectSummary, ParsedQuery
from gsg_core.registry import PluginSpec


@dataclass
class MockConfig:
    """Scripted replies of the ``mock`` LLM."""

    categories: dict[str, str] = field(default_factory=dict)
    """Label -> category; an object takes the category of its first label found here."""
    names: dict[str, str] = field(default_factory=dict)
    """Label -> the name to reply with (default: the object's first label)."""
    choices: dict[str, list[int]] = field(default_factory=dict)
    """Query text -> object ids to return for the llm retrieval mode, best first."""
    parses: dict[str, dict[str, str]] = field(default_factory=dict)
    """Query text -> {"target", "anchor", "relation"} for the hierarchical mode's parser."""
    replies_path: Path | None = None
    """JSON file with any of the four tables above (the config's entries override it)."""
    default_category: str | None = "Ordinary"
    """Category for a label in no table; null = raise LLMError (a strict script)."""


class MockLLM:
    """Replies from the tables; records each call in ``calls``."""

    def __init__(self, cfg: MockConfig) -> None:
        tables: dict = {"categories": {}, "names": {}, "choices": {}, "parses": {}}
        if cfg.replies_path is not None:
            p = Path(cfg.replies_path)
            try:
                data = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise ConfigError(f"llm.replies_path: cannot read {p}: {exc}") from None
            if not isinstance(data, dict) or not set(data) <= set(tables):
                raise ConfigError(
                    f"llm.replies_path: {p} must be an object with keys among {sorted(tables)}"
                )
            for k, v in data.items():
                tables[k].update(v)
        for k in tables:
            tables[k].update(getattr(cfg, k))
        bad = {k: v for k, v in tables["categories"].items() if v not in CATEGORIES}
        if bad or (cfg.default_category is not None and cfg.default_category not in CATEGORIES):
            raise ConfigError(f"llm (mock): unknown categories {bad or cfg.default_category}")
        self.cfg = cfg
        self.categories = {k.lower(): v for k, v in tables["categories"].items()}
        self.names = {k.lower(): v for k, v in tables["names"].items()}
        self.choices = {k.lower(): list(v) for k, v in tables["choices"].items()}
        self.parses = {k.lower(): v for k, v in tables["parses"].items()}
        self.calls: list[tuple[str, object]] = []

    def classify(self, objects: Sequence[ObjectLabels]) -> list[ObjectClass]:
        self.calls.append(("classify", list(objects)))
        out = []
        for o in objects:
            cat = next(
                (self.categories[lb.lower()] for lb in o.labels if lb.lower() in self.categories),
                None,
            )
            if cat is None:
                if self.cfg.default_category is None:
                    raise LLMError(f"mock llm: no scripted category for labels {list(o.labels)}")
                cat = self.cfg.default_category
            first = o.labels[0] if o.labels else "unknown"
            out.append(ObjectClass(o.idx, self.names.get(first.lower(), first), cat))
        return out

    def choose_objects(self, query: str, objects: Sequence[ObjectSummary], top_k: int) -> list[int]:
        self.calls.append(("choose_objects", (query, list(objects), top_k)))
        key = query.strip().lower()
        if key not in self.choices:
            raise LLMError(f"mock llm: no scripted choice for query {query!r}")
        return self.choices[key][:top_k]

    def parse_query(self, query: str) -> ParsedQuery:
        self.calls.append(("parse_query", query))
        p = self.parses.get(query.strip().lower())
        if p is None:
            from gsg_core.graph.retrieval import parse_query_rules

            return parse_query_rules(query)
        if "target" not in p:
            raise LLMError(f"mock llm: scripted parse of {query!r} has no 'target'")
        return ParsedQuery(
            p["target"], p.get("anchor"), p.get("relation", "on" if p.get("anchor") else None)
        )


PLUGIN_SPECS = [
    PluginSpec("mock", "llm", MockConfig, MockLLM, "scripted replies from the config (for tests)")
]
