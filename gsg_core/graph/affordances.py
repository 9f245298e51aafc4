"""What objects are for: the affordance table that offline retrieval and the synthetic queries share.

An :class:`Affordance` ("sit") has the phrasings that ask for it (regular expressions searched in
a lower-cased query with single spaces: ``\\bsit\\b``), example requests (``"something to sit
on"``, used by the synthetic scenes' ``queries.jsonl``) and the object labels that afford it
(chair, sofa, stool, bench, ...). :func:`match_affordances` names the affordances a query asks
for; :func:`labels_for` gives their labels.

When a narrower affordance matches together with the broader one it names in ``narrows``
("open with my keys" matches ``lock`` and ``open``), only the narrower one counts.

The table is common sense written down, not learned: a label missing from it is never an answer
to an affordance query on the offline path (a real LLM, ``--mode llm``, is not bound by it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Affordance:
    """One use of objects."""

    name: str
    patterns: tuple[str, ...]
    """Regular expressions; any one found in the query means it asks for this affordance."""
    requests: tuple[str, ...]
    """Example requests, each matched by ``patterns`` (the synthetic queries use them)."""
    labels: tuple[str, ...]
    """Object labels (lower case) that afford it."""
    narrows: str | None = None
    """A broader affordance this one replaces when both match."""


AFFORDANCES: tuple[Affordance, ...] = (
    Affordance(
        "sit",
        (r"\bsit\b", r"\bsitting\b", r"\bseat\b", r"\bsit down\b"),
        ("something to sit on", "something I can sit on", "a place to sit down"),
        ("chair", "armchair", "office chair", "sofa", "couch", "stool", "bar stool", "bench",
         "ottoman"),  # fmt: skip
    ),
    Affordance(
        "lie",
        (r"\blie\b", r"\blying\b", r"\bsleep\b", r"\bnap\b"),
        ("something to lie down on", "somewhere I can sleep", "a place to take a nap"),
        ("bed", "sofa", "couch"),
    ),
    Affordance(
        "lock",
        (r"\bkeys?\b", r"\block(?:ed|able)?\b", r"\bunlock\b"),
        ("something I can open with my keys", "something that can be locked"),
        ("door", "cabinet", "drawer", "filing cabinet", "wardrobe", "locker", "safe"),
        narrows="open",
    ),
    Affordance(
        "open",
        (r"\bopen(?:ed)?\b",),
        ("something I can open", "something that can be opened"),
        ("door", "window", "cabinet", "drawer", "filing cabinet", "wardrobe", "locker", "safe",
         "cupboard", "box", "fridge", "refrigerator", "oven", "microwave", "dishwasher",
         "washing machine"),  # fmt: skip
    ),
    Affordance(
        "put on",
        (r"\b(?:put|place|set|lay)\b.*\bon\b", r"\bsurface\b"),
        ("something to put my cup on", "a surface to work at", "somewhere to set a plate on"),
        ("table", "desk", "counter", "countertop", "kitchen counter", "coffee table",
         "side table", "dining table", "end table", "nightstand", "shelf", "workbench"),  # fmt: skip
    ),
    Affordance(
        "store",
        (r"\bstore\b", r"\bstorage\b", r"\bkeep (?:my |the )?(?:things|stuff|clothes)\b",
         r"\bput (?:\w+ )?away\b"),  # fmt: skip
        ("something to store things in", "somewhere I can keep my things"),
        ("cabinet", "shelf", "bookshelf", "bookcase", "drawer", "wardrobe", "closet", "cupboard",
         "dresser", "chest of drawers", "box", "basket"),  # fmt: skip
    ),
    Affordance(
        "drink",
        (r"\bdrink\b", r"\bthirsty\b", r"\bsip\b"),
        ("something to drink from", "something I can drink out of", "something for when I am thirsty"),
        ("cup", "mug", "glass", "wine glass", "bottle"),
    ),
    Affordance(
        "eat",
        (r"\beat\b", r"\bfood\b", r"\bsoup\b", r"\bcereal\b", r"\bserve\b"),
        ("something to eat soup from", "something to serve food in"),
        ("bowl", "plate"),
    ),
    Affordance(
        "read",
        (r"\bread\b", r"\breading\b"),
        ("something to read", "something I can read"),
        ("book", "books", "magazine", "newspaper", "picture book"),
    ),
    Affordance(
        "compute",
        (r"\bemails?\b", r"\btype\b", r"\binternet\b", r"\bbrowse\b", r"\bcomputer\b", r"\bcode\b"),
        ("something to check my email on", "something I can type on"),
        ("laptop", "computer", "tablet", "keyboard"),
    ),
    Affordance(
        "rest head",
        (r"\bhead\b", r"\bcuddle\b"),
        ("something to rest my head on", "something soft for my head"),
        ("pillow", "cushion"),
    ),
    Affordance(
        "water",
        (r"^(?!.*\bdrink).*\bwater(?:ed|ing)?\b",),
        ("something that needs watering", "something I should water"),
        ("plant", "flower", "flowers"),
    ),
    Affordance(
        "hold flowers",
        (r"\bflowers?\b", r"\bbouquet\b"),
        ("something to put flowers in", "something for a bouquet"),
        ("vase",),
    ),
    Affordance(
        "pack",
        (r"\bpack\b", r"\bcarry\b", r"\bship\b", r"\bmove (?:house|out)\b"),
        ("something to pack things in", "something I can carry things in"),
        ("box", "bag", "backpack", "basket", "suitcase"),
    ),
    Affordance(
        "look at",
        (r"\bdecorat\w*\b", r"\bart\b", r"\bartwork\b", r"\blook at\b", r"\badmire\b"),
        ("something nice to look at", "a piece of art", "a decoration for the wall"),
        ("picture", "painting", "poster", "photo", "picture frame"),
    ),
    Affordance(
        "look outside",
        (r"\boutside\b", r"\bfresh air\b", r"\bdaylight\b", r"\bsunlight\b", r"\bview\b"),
        ("something to look outside through", "something that lets fresh air into the room"),
        ("window",),
    ),
    Affordance(
        "leave",
        (r"\bleave the room\b", r"\bleave\b", r"\benter\b", r"\bexit\b", r"\bwalk through\b"),
        ("something I can leave the room through", "a way to exit"),
        ("door",),
    ),
    Affordance(
        "light",
        (r"\blight(?:s|ing)?\b(?! box)", r"\billuminat\w*\b", r"\bbright\w*\b", r"\bdark\b"),
        ("something that gives light", "something to brighten the room"),
        ("lamp", "floor lamp", "table lamp", "desk lamp", "ceiling lamp", "ceiling light",
         "chandelier", "light"),  # fmt: skip
    ),
    Affordance(
        "cook",
        (r"\bcook\w*\b", r"\bheat up\b", r"\bwarm up\b", r"\bbake\b", r"\bboil\b"),
        ("something to cook with", "something to heat up a meal"),
        ("stove", "oven", "microwave", "pan", "pot", "kettle", "toaster"),
    ),
    Affordance(
        "wash",
        (r"\bwash\w*\b", r"\brinse\b", r"\bclean (?:my|the) (?:hands|dishes)\b"),
        ("something to wash my hands in",),
        ("sink", "bathtub", "shower", "washing machine", "dishwasher"),
    ),
    Affordance(
        "throw away",
        (r"\bthrow\b.*\baway\b", r"\btrash\b", r"\brubbish\b", r"\bgarbage\b"),
        ("something to throw rubbish into",),
        ("trash can", "trash bin", "bin", "wastebasket"),
    ),
    Affordance(
        "tell time",
        (r"\btime\b", r"\bhow late\b"),
        ("something that tells the time",),
        ("clock", "wall clock", "alarm clock"),
    ),
)
"""The built-in affordances (``docs/scene-graph.md`` lists them)."""

BY_NAME: dict[str, Affordance] = {a.name: a for a in AFFORDANCES}

_COMPILED = tuple((a, tuple(re.compile(p) for p in a.patterns)) for a in AFFORDANCES)


def normal_text(text: str) -> str:
    """Lower case, '_'/'-' as spaces, punctuation other than apostrophes dropped, single spaces."""
    s = text.lower().replace("_", " ").replace("-", " ")
    return " ".join(re.sub(r"[^a-z0-9' ]+", " ", s).split())


def match_affordances(text: str) -> tuple[Affordance, ...]:
    """The affordances ``text`` asks for, in table order (a narrower one hides what it narrows)."""
    s = normal_text(text)
    found = [a for a, pats in _COMPILED if any(p.search(s) for p in pats)]
    hidden = {a.narrows for a in found if a.narrows}
    return tuple(a for a in found if a.name not in hidden)


def labels_for(affordances: tuple[Affordance, ...]) -> tuple[str, ...]:
    """The labels of ``affordances`` (their union, first occurrence first)."""
    out: dict[str, None] = {}
    for a in affordances:
        out.update(dict.fromkeys(a.labels))
    return tuple(out)


def affords(label: str, affordance: Affordance) -> bool:
    """Whether an object labelled ``label`` affords ``affordance`` (exact label, lower case)."""
    return normal_text(label) in affordance.labels
