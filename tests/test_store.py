"""Map format v1: PLY round trip, objects/manifest round trip, load checks, atomic saves."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch

from gsg_core.errors import MapFormatError
from gsg_core.gaussians import Gaussians, ObjectTable
from gsg_core.io import ply, store
from gsg_core.mapping.keyframes import Keyframe
from gsg_core.types import Camera


def make_map(n: int = 50, seed: int = 0) -> tuple[Gaussians, ObjectTable]:
    g = torch.Generator().manual_seed(seed)
    ids = torch.randint(0, 3, (n,), generator=g)
    gs = Gaussians(
        means=torch.randn(n, 3, generator=g),
        log_radii=torch.randn(n, generator=g) - 3,
        opacity_logits=torch.randn(n, generator=g),
        colors=torch.rand(n, 3, generator=g),
        features=torch.rand(n, 3, generator=g),
        object_ids=ids,
    )
    table = ObjectTable()
    table.new_object(np.array([1.0, 0.0, 0.0, 0.0], np.float32), "cup")
    table.new_object(np.array([0.0, 0.6, 0.8, 0.0], np.float32), "table")
    table[1].fuse(np.array([0.0, 1.0, 0.0, 0.0], np.float32), "mug")
    table[1].fuse(np.array([1.0, 0.0, 0.0, 0.0], np.float32), "cup")
    table[2].category = "Asset"
    return gs, table


def test_ply_header_and_field_encoding(tmp_path: Path) -> None:
    gs, _ = make_map(7)
    p = tmp_path / "g.ply"
    ply.write_ply(p, gs)
    data = p.read_bytes()
    head = data[: data.index(b"end_header")].decode()
    assert "format binary_little_endian 1.0" in head
    assert "element vertex 7" in head
    names = [ln.split()[-1] for ln in head.splitlines() if ln.startswith("property")]
    assert names == [n for n, _ in ply.FIELDS]
    assert "property int object_id" in head
    # decode the body independently with the documented layout
    body = data[data.index(b"end_header\n") + len(b"end_header\n") :]
    dt = np.dtype([(n, "<" + t) for n, t in ply.FIELDS])
    rec = np.frombuffer(body, dtype=dt)
    assert len(rec) == 7 and len(body) == 7 * dt.itemsize
    np.testing.assert_allclose(
        rec["f_dc_1"], (gs.colors[:, 1].numpy() - 0.5) / 0.28209479, rtol=1e-6
    )
    np.testing.assert_allclose(rec["scale_2"], gs.log_radii.numpy())
    np.testing.assert_allclose(rec["opacity"], gs.opacity_logits.numpy())
    assert (rec["rot_0"] == 1).all() and (rec["rot_3"] == 0).all() and (rec["nx"] == 0).all()
    np.testing.assert_array_equal(rec["object_id"], gs.object_ids.numpy())


def test_ply_round_trip(tmp_path: Path) -> None:
    gs, _ = make_map(100, seed=3)
    ply.write_ply(tmp_path / "g.ply", gs)
    back = ply.read_ply(tmp_path / "g.ply")
    for name in ("means", "log_radii", "opacity_logits", "features"):
        torch.testing.assert_close(getattr(back, name), getattr(gs, name), rtol=0, atol=0)
    torch.testing.assert_close(back.colors, gs.colors, rtol=0, atol=1e-6)
    assert torch.equal(back.object_ids, gs.object_ids) and back.object_ids.dtype == torch.int64


def test_ply_empty_and_truncated(tmp_path: Path) -> None:
    ply.write_ply(tmp_path / "e.ply", Gaussians.empty())
    assert len(ply.read_ply(tmp_path / "e.ply")) == 0
    gs, _ = make_map(10)
    ply.write_ply(tmp_path / "t.ply", gs)
    data = (tmp_path / "t.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(data[:-5])
    with pytest.raises(MapFormatError, match="truncated"):
        ply.read_ply(tmp_path / "t.ply")


def test_save_load_round_trip(tmp_path: Path) -> None:
    gs, table = make_map()
    graph = {"directed": True, "multigraph": False, "graph": {}, "nodes": [{"id": 0}], "links": []}
    cam = Camera(50.0, 50.0, 8.0, 6.0, 16, 12)
    kf = Keyframe(
        4,
        np.full((12, 16, 3), 7, np.uint8),
        np.ones((12, 16), np.float32),
        np.eye(4),
        np.zeros((12, 16), np.int32),
        cam,
    )
    cfg = {"source": {"type": "synthetic", "preset": "small"}, "mapping": {"iterations": 3}}
    out = store.save_map(
        tmp_path / "map",
        gs,
        table,
        frames_seen=12,
        graph=graph,
        config=cfg,
        keyframes=[kf],
        stats={"s_per_frame": 0.5},
    )
    m = store.load_map(out, keyframes=True)
    assert m.manifest.frames_seen == 12 and m.manifest.n_gaussians == len(gs)
    assert m.manifest.source == cfg["source"] and m.manifest.config == cfg
    assert m.graph == graph
    assert m.objects.ids() == [1, 2] and m.objects.next_id == 3
    assert m.objects[1].label_counts == Counter({"cup": 2, "mug": 1}) and m.objects[1].n_obs == 3
    assert m.objects[2].category == "Asset"
    np.testing.assert_array_equal(m.objects.feature_matrix(), table.feature_matrix())
    assert torch.equal(m.gaussians.means, gs.means)
    assert len(m.keyframes) == 1 and m.keyframes[0].index == 4 and m.keyframes[0].camera == cam
    recs = json.loads((out / "objects.json").read_text())
    assert [r["id"] for r in recs] == [1, 2]
    sel = gs.object_ids == 2
    pts = gs.means[sel].double().numpy()
    box = np.percentile(pts, [2.0, 98.0], axis=0) if len(pts) >= 10 else (pts.min(0), pts.max(0))
    np.testing.assert_allclose(recs[1]["center"], (box[0] + box[1]) / 2, atol=1e-6)  # box middle
    np.testing.assert_allclose(recs[1]["bbox_min"], box[0], atol=1e-6)
    assert recs[1]["n_gaussians"] == int(sel.sum()) and recs[1]["label"] == "table"
    assert set(recs[0]) >= {
        "id",
        "label",
        "labels",
        "category",
        "n_obs",
        "n_gaussians",
        "center",
        "bbox_min",
        "bbox_max",
    }
    assert np.load(out / "object_features.npy").shape == (2, 4)
    import yaml

    assert yaml.safe_load((out / "config.yaml").read_text()) == cfg


def test_object_without_gaussians_has_null_center(tmp_path: Path) -> None:
    gs, table = make_map()
    table.new_object(np.zeros(4, np.float32), "ghost")
    store.save_map(tmp_path / "m", gs, table, frames_seen=1)
    recs = json.loads((tmp_path / "m" / "objects.json").read_text())
    assert recs[2]["center"] is None and recs[2]["n_gaussians"] == 0
    assert store.load_map(tmp_path / "m").graph is None


def _edit_json(p: Path, fn) -> None:
    p.write_text(json.dumps(fn(json.loads(p.read_text()))))


def test_load_names_what_is_wrong(tmp_path: Path) -> None:
    gs, table = make_map()
    m = tmp_path / "m"
    store.save_map(m, gs, table, frames_seen=1)
    with pytest.raises(MapFormatError, match="manifest.json is missing"):
        store.load_map(tmp_path)
    _edit_json(m / "manifest.json", lambda d: {**d, "version": 2})
    with pytest.raises(MapFormatError, match="version 2.*newer"):
        store.load_map(m)
    _edit_json(m / "manifest.json", lambda d: {**d, "version": 1, "n_gaussians": 3})
    with pytest.raises(MapFormatError, match="50 vertices, manifest says 3"):
        store.load_map(m)
    _edit_json(m / "manifest.json", lambda d: {**d, "n_gaussians": 50})
    np.save(m / "object_features.npy", np.zeros((2, 5), np.float32))
    with pytest.raises(
        MapFormatError, match=r"object_features.npy: shape \[2, 5\], expected \[2, 4\]"
    ):
        store.load_map(m)
    np.save(m / "object_features.npy", np.zeros((2, 4), np.float32))
    _edit_json(m / "objects.json", lambda d: d[:1])
    with pytest.raises(MapFormatError, match="1 objects, manifest says 2"):
        store.load_map(m)
    _edit_json(m / "manifest.json", lambda d: {**d, "format": "something"})
    with pytest.raises(MapFormatError, match="format is 'something'"):
        store.load_map(m)


def test_unknown_object_id_in_ply(tmp_path: Path) -> None:
    gs, table = make_map()
    table.remove(2)
    with pytest.raises(MapFormatError, match=r"object ids \[2\]"):
        store.save_map(tmp_path / "m", gs, table, frames_seen=1)
        store.load_map(tmp_path / "m")


def test_crash_during_save_keeps_old_map(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gs, table = make_map()
    m = tmp_path / "m"
    store.save_map(m, gs, table, frames_seen=5)
    bigger, table2 = make_map(80, seed=1)

    def boom(path, g):
        Path(path).write_bytes(b"ply\nhalf a file")
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(store, "write_ply", boom)
    with pytest.raises(OSError, match="simulated"):
        store.save_map(m, bigger, table2, frames_seen=9)
    loaded = store.load_map(m)
    assert loaded.manifest.frames_seen == 5 and len(loaded.gaussians) == 50
    assert [p.name for p in tmp_path.iterdir()] == ["m"]  # the half-built sibling is gone


def test_extra_files_travel_with_the_map(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gs, table = make_map()
    m = tmp_path / "m"
    store.save_map(m, gs, table, frames_seen=5, extra_files={"changes.jsonl": '{"a": 1}\n'})
    assert (m / "changes.jsonl").read_text() == '{"a": 1}\n'
    # a save that fails keeps the old map and its old changes file together
    monkeypatch.setattr(store, "write_ply", lambda p, g: (_ for _ in ()).throw(OSError("full")))
    with pytest.raises(OSError):
        store.save_map(m, gs, table, frames_seen=9, extra_files={"changes.jsonl": "new\n"})
    assert (m / "changes.jsonl").read_text() == '{"a": 1}\n'
    monkeypatch.undo()
    store.save_map(m, gs, table, frames_seen=9)  # a map saved without it has none
    assert not (m / "changes.jsonl").exists()
    for bad in ("gaussians.ply", "manifest.json", "../x", ".hidden"):
        with pytest.raises(ValueError, match="not allowed"):
            store.save_map(m, gs, table, frames_seen=9, extra_files={bad: ""})


def test_crash_between_renames_is_recovered(tmp_path: Path) -> None:
    gs, table = make_map()
    m = tmp_path / "m"
    store.save_map(m, gs, table, frames_seen=5)
    os.replace(m, tmp_path / ".m.old")  # the state right after the first rename of a save
    assert store.load_map(m).manifest.frames_seen == 5


_SAVER = """
import sys, numpy as np, torch
sys.path.insert(0, {tests!r})
from test_store import make_map
from gsg_core.io import store
i = 0
while True:
    gs, table = make_map(2000 + 10 * (i % 50), seed=i)
    store.save_map({path!r}, gs, table, frames_seen=i)
    print(i, flush=True)
    i += 1
"""


def test_sigkill_during_saves_leaves_a_loadable_map(tmp_path: Path) -> None:
    m = tmp_path / "m"
    code = _SAVER.format(tests=str(Path(__file__).parent), path=str(m))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        for _ in range(3):  # wait until a few saves completed
            if not proc.stdout.readline():
                pytest.fail("saver process died")
        time.sleep(0.137)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    loaded = store.load_map(m)
    i = loaded.manifest.frames_seen
    assert i >= 2 and len(loaded.gaussians) == 2000 + 10 * (i % 50)
