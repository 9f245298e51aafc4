"""Hand-built rooms with known support relations, for the scene-graph and retrieval tests.

Every object is a box filled with Gaussians (seeded), so the boxes the graph sees come from
``object_extents`` exactly as in a real map. The sofa is a seat (top z = 0.45) with a backrest
(top z = 0.85) behind it, so a pillow on the seat lies below the sofa's box top.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence

import numpy as np
import torch

from gsg_core.gaussians import Gaussians, MapObject, ObjectTable

# id: (label, category, [(box_min, box_max), ...] parts, true parent id or 0 for the room)
ROOM = {
    1: ("table", "Asset", [((0.0, 0.0, 0.0), (1.0, 1.0, 0.75))], 0),
    2: ("desk", "Asset", [((2.0, 0.0, 0.0), (3.2, 0.6, 0.70))], 0),
    3: (
        "sofa",
        "Asset",
        [((0.0, 3.0, 0.0), (2.0, 3.7, 0.45)), ((0.0, 3.7, 0.0), (2.0, 3.9, 0.85))],
        0,
    ),
    4: ("bed", "Asset", [((3.0, 2.0, 0.0), (5.0, 4.0, 0.55))], 0),
    5: ("shelf", "Asset", [((5.5, 0.0, 0.0), (6.0, 0.4, 1.80))], 0),
    6: ("picture", "Standalone", [((2.0, 4.48, 1.2), (2.8, 4.5, 1.8))], 0),
    7: ("stool", "Standalone", [((4.0, 0.5, 0.0), (4.4, 0.9, 0.6))], 0),
    10: ("cup", "Ordinary", [((0.46, 0.46, 0.75), (0.54, 0.54, 0.85))], 1),
    11: ("book", "Ordinary", [((0.1, 0.6, 0.75), (0.3, 0.9, 0.79))], 1),
    12: ("laptop", "Ordinary", [((2.3, 0.1, 0.70), (2.7, 0.4, 0.72))], 2),
    13: ("pillow", "Ordinary", [((0.8, 3.2, 0.45), (1.2, 3.5, 0.65))], 3),
    14: ("pillow", "Ordinary", [((3.8, 2.8, 0.55), (4.2, 3.2, 0.70))], 4),
    15: ("vase", "Ordinary", [((5.7, 0.1, 1.80), (5.8, 0.2, 2.00))], 5),
    16: ("cup", "Ordinary", [((1.46, 1.46, 0.0), (1.54, 1.54, 0.1))], 0),  # on the floor
    17: ("box", "Ordinary", [((0.4, 0.1, 1.35), (0.6, 0.3, 1.45))], 0),  # far above the table
    18: ("bottle", "Ordinary", [((4.1, 0.6, 0.6), (4.2, 0.7, 0.85))], 0),  # on a Standalone stool
}


def true_on_edges(room: dict = ROOM) -> set[tuple[int, int]]:
    return {(i, p) for i, (_, cat, _, p) in room.items() if cat == "Ordinary" and p != 0}


def room_gaussians(room: dict = ROOM, per_part: int = 300, seed: int = 0) -> Gaussians:
    """Gaussians filling every part of every object (uniform in the box), plus a floor."""
    rng = np.random.default_rng(seed)
    means, ids = [], []
    for oid, (_, _, parts, _) in room.items():
        for lo, hi in parts:
            means.append(rng.uniform(lo, hi, size=(per_part, 3)))
            ids.append(np.full(per_part, oid))
    floor = np.c_[rng.uniform(-0.5, 6.5, (500, 2)), np.zeros(500)]
    means.append(floor)
    ids.append(np.zeros(500, dtype=np.int64))
    m = torch.tensor(np.concatenate(means), dtype=torch.float32)
    n = len(m)
    return Gaussians(
        means=m,
        log_radii=torch.full((n,), -4.0),
        opacity_logits=torch.zeros(n),
        colors=torch.full((n, 3), 0.5),
        features=torch.zeros(n, 3),
        object_ids=torch.tensor(np.concatenate(ids), dtype=torch.int64),
    )


class WordEmbedder:
    """Test embedder: bag of words over a fixed vocabulary, L2-normalised (independent of the
    project's label_text embedder)."""

    def __init__(self, vocab: Sequence[str]) -> None:
        self.vocab = {w: i for i, w in enumerate(sorted(set(vocab)))}
        self.dim = len(self.vocab) + 1  # last bucket: unknown words

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        out = np.zeros((len(texts), self.dim), dtype=np.float32)
        for r, t in enumerate(texts):
            for w in re.findall(r"[a-z]+", t.lower()):
                if w in ("the", "a", "an", "on", "of", "in"):
                    continue
                out[r, self.vocab.get(w, self.dim - 1)] += 1.0
            n = np.linalg.norm(out[r])
            if n > 0:
                out[r] /= n
        return out

    def embed_detections(self, frame, detections):
        return detections


def room_table(
    room: dict = ROOM, embedder=None, with_categories: bool = True, extra_labels: dict | None = None
) -> ObjectTable:
    """The ObjectTable of ``room``; features from ``embedder`` (default: a WordEmbedder)."""
    emb = embedder or WordEmbedder([w for v in room.values() for w in v[0].split()])
    table = ObjectTable(feature_dim=emb.dim)
    for oid, (label, cat, _, _) in room.items():
        counts = Counter({label: 5})
        for k, v in (extra_labels or {}).get(oid, {}).items():
            counts[k] = v
        table.objects[oid] = MapObject(
            id=oid,
            feature=emb.embed_text([label])[0],
            n_obs=5,
            label_counts=counts,
            category=cat if with_categories else None,
        )
    table.next_id = max(room) + 1
    return table


def registry_with_test_plugins(vocab: Sequence[str]):
    """The installed plugins plus a ``test_words`` embedder (a WordEmbedder over ``vocab``), and
    stand-ins for default plugins another engineer has not landed yet (they cannot be built:
    their factory raises), so that ``load_run_config`` resolves the default sections."""
    from dataclasses import dataclass

    from gsg_core import hookimpl
    from gsg_core.config import DEFAULT_TYPES, PLUGIN_SECTIONS
    from gsg_core.errors import PluginUnavailableError
    from gsg_core.registry import PluginSpec, Registry

    reg = Registry.load()

    @dataclass
    class NoOptions:
        """No options."""

    def unavailable(cfg):
        raise PluginUnavailableError("stand-in of a default plugin that is not installed yet")

    specs = {k: [] for k in PLUGIN_SECTIONS.values()}
    specs["embedder"].append(
        PluginSpec(
            "test_words",
            "embedder",
            NoOptions,
            lambda cfg: WordEmbedder(vocab),
            "bag-of-words test embedder",
        )  # fmt: skip
    )
    for section, name in DEFAULT_TYPES.items():
        kind = PLUGIN_SECTIONS[section]
        if name != "auto" and name not in reg.names(kind):
            specs[kind].append(PluginSpec(name, kind, NoOptions, unavailable, "test stand-in"))
    if not reg.names("renderer"):
        specs["renderer"].append(PluginSpec("stand_in", "renderer", NoOptions, unavailable, "x"))

    class TestPlugins:
        @hookimpl
        def gsg_register_sources(self):
            return specs["source"]

        @hookimpl
        def gsg_register_detectors(self):
            return specs["detector"]

        @hookimpl
        def gsg_register_segmenters(self):
            return specs["segmenter"]

        @hookimpl
        def gsg_register_embedders(self):
            return specs["embedder"]

        @hookimpl
        def gsg_register_renderers(self):
            return specs["renderer"]

        @hookimpl
        def gsg_register_llms(self):
            return specs["llm"]

    reg.register_module(TestPlugins(), "tests", "tests")
    return reg


ROOM_VOCAB = sorted({w for v in ROOM.values() for w in v[0].split()})
"""Vocabulary of the room's labels (the WordEmbedder that room_table uses by default)."""


def save_room_map(path, room: dict = ROOM, with_graph: bool = True, embedder_type: str = "test_words",
                  table=None):  # fmt: skip
    """Write the room as a format-v1 map (gsg_core.io.store.save_map) and return its path."""
    from gsg_core.graph.scene_graph import GraphConfig, build_scene_graph, graph_to_dict
    from gsg_core.io.store import save_map

    table = table or room_table(room)
    gauss = room_gaussians(room)
    graph = graph_to_dict(build_scene_graph(table, gauss, GraphConfig())) if with_graph else None
    return save_map(path, gauss, table, frames_seen=1, graph=graph,
                    config={"embedder": {"type": embedder_type}})  # fmt: skip
