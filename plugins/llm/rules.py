"""LLM plugin ``rules``: offline, deterministic object categories from a label table.

Lookup of one label (lower-cased, punctuation and extra spaces removed):
1. the whole label in the table (config ``extra`` first, then the built-in table);
2. its word suffixes, longest first ("small coffee table" -> "coffee table" -> "table"), so the
   head noun of an English noun phrase decides;
3. each word from the right, then each word with a plural "s"/"es" dropped;
4. otherwise ``default_category`` (Ordinary: most unknown things are small and movable).

An object's category is that of its first label (the most frequent) that the table knows; its name
is its first label. The table holds every label of the affordance table
(:mod:`gsg_core.graph.affordances`). The query parser is the core's rule-based one (hierarchical
retrieval splits a negation off before it and expands affordances after it); choosing objects for
the ``llm`` retrieval mode needs a real LLM, so ``choose_objects`` raises LLMError.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field

from gsg_core.errors import ConfigError, LLMError
from gsg_core.interfaces import (
    CATEGORIES,
    ObjectClass,
    ObjectLabels,
    ObjectSummary,
    ParsedQuery,
)
from gsg_core.registry import PluginSpec

_A, _O, _S = "Asset", "Ordinary", "Standalone"

TABLE: dict[str, str] = {
    # Assets: floor furniture that supports or stores things.
    **dict.fromkeys(
        [
            "table",
            "desk",
            "cabinet",
            "sofa",
            "couch",
            "bed",
            "shelf",
            "shelves",
            "bookshelf",
            "bookcase",
            "counter",
            "countertop",
            "dresser",
            "wardrobe",
            "closet",
            "nightstand",
            "side table",
            "coffee table",
            "dining table",
            "end table",
            "tv stand",
            "sideboard",
            "cupboard",
            "chest of drawers",
            "drawer",
            "island",
            "bench",
            "ottoman",
            "armchair",
            "bed frame",
            "stand",
            "cart",
            "workbench",
            "rack",
            "console",
            "credenza",
            "buffet",
            "refrigerator",
            "fridge",
            "stove",
            "oven",
            "dishwasher",
            "washing machine",
            "sink",
            "bathtub",
            "toilet",
            "piano",
            "filing cabinet",
            "kitchen counter",
            "kitchen island",
            "locker",
            "safe",
        ],
        _A,
    ),
    # Standalone: hung on walls / ceilings, embedded, or freestanding and independent.
    **dict.fromkeys(
        [
            "picture",
            "painting",
            "poster",
            "photo",
            "frame",
            "picture frame",
            "window",
            "door",
            "stool",
            "floor lamp",
            "lamp",
            "ceiling lamp",
            "ceiling light",
            "chandelier",
            "light",
            "mirror",
            "clock",
            "wall clock",
            "curtain",
            "blinds",
            "radiator",
            "vent",
            "fan",
            "ceiling fan",
            "air conditioner",
            "tv",
            "television",
            "whiteboard",
            "blackboard",
            "board",
            "switch",
            "light switch",
            "outlet",
            "socket",
            "shower",
            "column",
            "pillar",
            "stairs",
            "rug",
            "carpet",
            "mat",
            "doormat",
            "trash can",
            "trash bin",
            "bin",
            "wastebasket",
            "chair",
            "office chair",
            "coat rack",
            "speaker",
            "heater",
            "bar stool",
        ],
        _S,
    ),
    # Ordinary: small movable things (the default, listed so they never hit a word rule).
    **dict.fromkeys(
        [
            "book",
            "books",
            "cup",
            "mug",
            "bottle",
            "bowl",
            "laptop",
            "pillow",
            "cushion",
            "plant",
            "box",
            "vase",
            "keyboard",
            "mouse",
            "phone",
            "remote",
            "remote control",
            "plate",
            "glass",
            "can",
            "jar",
            "basket",
            "bag",
            "backpack",
            "toy",
            "candle",
            "table lamp",
            "desk lamp",
            "monitor",
            "screen",
            "teapot",
            "kettle",
            "pan",
            "pot",
            "knife",
            "fork",
            "spoon",
            "towel",
            "blanket",
            "clothes",
            "shoe",
            "hat",
            "magazine",
            "newspaper",
            "paper",
            "notebook",
            "pen",
            "pencil",
            "tissue box",
            "soap",
            "flower",
            "flowers",
            "fruit",
            "apple",
            "banana",
            "orange",
            "statue",
            "sculpture",
            "figurine",
            "camera",
            "headphones",
            "tablet",
            "printer",
            "microwave",
            "toaster",
            "coffee maker",
            "blender",
            "container",
            "tray",
            "tin",
            "alarm clock",
            "cutting board",
            "wine glass",
            "picture book",
            "computer",
            "suitcase",
        ],
        _O,
    ),
}
"""Built-in label -> category table (lower case). Multi-word entries beat their head noun."""

_WORD = re.compile(r"[^a-z0-9 ]+")


def normalise(label: str) -> str:
    """Lower case, '_'/'-' as spaces, punctuation dropped, single spaces."""
    s = label.lower().replace("_", " ").replace("-", " ")
    return " ".join(_WORD.sub(" ", s).split())


def _singular(word: str) -> list[str]:
    out = []
    if word.endswith("ves") and len(word) > 4:
        out.append(word[:-3] + "f")
    if word.endswith("ies") and len(word) > 4:
        out.append(word[:-3] + "y")
    if word.endswith("es") and len(word) > 3:
        out.append(word[:-2])
    if word.endswith("s") and len(word) > 2:
        out.append(word[:-1])
    return out


def lookup(label: str, table: dict[str, str]) -> str | None:
    """Category of ``label`` by the rules of the module docstring, or None if nothing matches."""
    s = normalise(label)
    if not s:
        return None
    if s in table:
        return table[s]
    words = s.split()
    for i in range(1, len(words)):  # suffixes, longest first
        suffix = " ".join(words[i:])
        if suffix in table:
            return table[suffix]
    for w in reversed(words):
        if w in table:
            return table[w]
    for w in reversed(words):
        for sing in _singular(w):
            if sing in table:
                return table[sing]
    return None


@dataclass
class RulesConfig:
    """Options of the offline ``rules`` classifier."""

    extra: dict[str, str] = field(default_factory=dict)
    """More label -> category entries (Asset | Ordinary | Standalone); they override the table."""
    default_category: str = _O
    """Category of a label that no rule matches."""

    def __post_init__(self) -> None:
        for k, v in {**self.extra, "<default_category>": self.default_category}.items():
            if v not in CATEGORIES:
                raise ConfigError(
                    f"llm.extra[{k!r}]: unknown category {v!r}; expected one of {', '.join(CATEGORIES)}"
                    if k != "<default_category>"
                    else f"llm.default_category: unknown category {v!r}; expected one of "
                    f"{', '.join(CATEGORIES)}"
                )


class RulesClassifier:
    """Deterministic classifier and offline query parser."""

    def __init__(self, cfg: RulesConfig) -> None:
        self.cfg = cfg
        self.table = {**TABLE, **{normalise(k): v for k, v in cfg.extra.items()}}

    def category(self, label: str) -> str:
        """Category of one label (the default when nothing matches)."""
        return lookup(label, self.table) or self.cfg.default_category

    def classify(self, objects: Sequence[ObjectLabels]) -> list[ObjectClass]:
        out = []
        for obj in objects:
            labels = [lb for lb in obj.labels if normalise(lb)] or ["unknown"]
            cat = next((c for c in (lookup(lb, self.table) for lb in labels) if c), None)
            out.append(ObjectClass(obj.idx, labels[0], cat or self.cfg.default_category))
        return out

    def parse_query(self, query: str) -> ParsedQuery:
        from gsg_core.graph.retrieval import parse_query_rules

        return parse_query_rules(query)

    def choose_objects(self, query: str, objects: Sequence[ObjectSummary], top_k: int) -> list[int]:
        raise LLMError(
            "the offline 'rules' LLM plugin cannot choose objects for a query (--mode llm); use "
            "--mode hierarchical or semantic, or configure a real LLM (--set llm.type=openai)"
        )


PLUGIN_SPECS = [
    PluginSpec(
        "rules",
        "llm",
        RulesConfig,
        RulesClassifier,
        "offline label -> category table and rule-based query parser (the default)",
    )
]
