"""The ``label_text`` embedder: offline features computed from a detection's label text.

It needs no weights, so the demo and the oracle-detector benchmarks run anywhere. A label (or a
query) becomes a bag of hashed features, summed and L2-normalised into ``dim`` numbers:

- every content word (lower-cased, split on anything that is not a letter or digit, stop words
  such as "a", "the", "image", "of" dropped, simple English plurals folded: "cups" -> "cup",
  "shelves" stays "shelve", "boxes" -> "box", "batteries" -> "battery");
- the last content word again, with weight ``head_weight`` (English compounds name the kind
  last: a "coffee table" is a table);
- the character n-grams (``ngram`` long, with word-boundary markers) of every word, with weight
  ``char_weight``, so that spelling variants ("bookshelf" / "book shelf") overlap.

Each feature is hashed with BLAKE2b (independent of Python's per-process hash seed) to
``hashes`` (index, sign) pairs. The same function embeds detection labels and text queries, so a semantic query
"coffee table" ranks "table" objects above "cup" objects. It knows nothing of meaning beyond
shared words and letters: "sofa" and "couch" are unrelated to it (docs/perception.md).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gsg_core.errors import ConfigError
from gsg_core.registry import PluginSpec
from gsg_core.types import Detection, Frame

STOP_WORDS = frozenset(
    "a an the of on in at to with and or for from this that these those is are some any "
    "image photo".split()
)
"""Words that carry no object identity ("an image of a cup" embeds like "cup")."""

_WORD = re.compile(r"[a-z0-9]+")


@dataclass
class LabelTextConfig:
    """Options of the ``label_text`` embedder."""

    dim: int = 1024
    """Feature dimension (hash buckets); CLIP ViT-H-14's is also 1024."""
    char_weight: float = 0.5
    """Weight of each word's character n-grams relative to the whole word."""
    head_weight: float = 1.0
    """Extra weight of the last content word (the head noun of a compound like 'coffee table')."""
    ngram: int = 3
    """Length of the character n-grams (with '<' and '>' marking the word boundaries)."""
    hashes: int = 2
    """Buckets per feature (each with its own hash and sign), so that one collision between two
    unrelated words costs 1/hashes of similarity instead of all of it."""

    def __post_init__(self) -> None:
        if self.dim < 8:
            raise ValueError(f"dim must be at least 8, got {self.dim}")
        if self.hashes < 1:
            raise ValueError(f"hashes must be at least 1, got {self.hashes}")
        if self.ngram < 2:
            raise ValueError(f"ngram must be at least 2, got {self.ngram}")
        if self.char_weight < 0 or self.head_weight < 0:
            raise ValueError("char_weight and head_weight must be >= 0")


def singular(word: str) -> str:
    """Fold simple English plurals (cups, boxes, batteries); leaves short words and -ss alone."""
    if len(word) <= 3 or word.endswith("ss"):
        return word
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith(("xes", "ches", "shes", "sses", "zes")):
        return word[:-2]
    if word.endswith("s") and not word.endswith(("us", "is")):
        return word[:-1]
    return word


def content_words(text: str) -> list[str]:
    """Lower-cased, singular content words of ``text`` ('_' and '-' separate words too)."""
    words = _WORD.findall(text.lower().replace("_", " "))
    return [singular(w) for w in words if w not in STOP_WORDS]


def _buckets(token: str, dim: int, k: int) -> list[tuple[int, float]]:
    """``k`` (index, sign) pairs for ``token``: BLAKE2b of the token, 4 bytes per pair."""
    digest = hashlib.blake2b(token.encode("utf-8"), digest_size=4 * k).digest()
    out = []
    for j in range(k):
        h = int.from_bytes(digest[4 * j : 4 * j + 4], "little")
        out.append(((h >> 1) % dim, 1.0 if h & 1 else -1.0))
    return out


def text_feature(text: str, cfg: LabelTextConfig) -> np.ndarray:
    """[dim] float32, L2-normalised feature of one label or query (see the module docstring).

    A text without content words maps to the fixed feature of the token '<empty>'.
    """
    words = content_words(text)
    v = np.zeros(cfg.dim, dtype=np.float64)

    def add(token: str, weight: float) -> None:
        w = weight / np.sqrt(cfg.hashes)
        for i, s in _buckets(token, cfg.dim, cfg.hashes):
            v[i] += s * w

    if not words:
        add("w:<empty>", 1.0)
    for w in words:
        add("w:" + w, 1.0)
        padded = f"<{w}>"
        grams = [padded[i : i + cfg.ngram] for i in range(max(1, len(padded) - cfg.ngram + 1))]
        for g in grams:
            add("c:" + g, cfg.char_weight / np.sqrt(len(grams)))
    if words and cfg.head_weight > 0:
        add("h:" + words[-1], cfg.head_weight)
    n = np.linalg.norm(v)
    if n == 0:  # all contributions cancelled in the buckets (possible only for tiny dims)
        v[_buckets("w:<empty>", cfg.dim, 1)[0][0]] = 1.0
        n = 1.0
    return (v / n).astype(np.float32)


class LabelTextEmbedder:
    """Embedder whose image feature is the feature of the detection's label text."""

    def __init__(self, cfg: LabelTextConfig) -> None:
        self.cfg = cfg
        self.dim = cfg.dim
        self._cache: dict[str, np.ndarray] = {}

    def _feature(self, text: str) -> np.ndarray:
        f = self._cache.get(text)
        if f is None:
            f = text_feature(text, self.cfg)
            if len(self._cache) < 100_000:
                self._cache[text] = f
        return f

    def embed_detections(self, frame: Frame, detections: list[Detection]) -> list[Detection]:
        for d in detections:
            d.feature = self._feature(d.label).copy()
        return detections

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        if isinstance(texts, str):
            raise ConfigError("embed_text takes a list of texts, got one string")
        if not texts:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.stack([self._feature(t) for t in texts]).astype(np.float32)


PLUGIN_SPECS = [
    PluginSpec(
        "label_text",
        "embedder",
        LabelTextConfig,
        LabelTextEmbedder,
        "offline features from the label text (shared words and letters; no weights needed)",
    ),
]
