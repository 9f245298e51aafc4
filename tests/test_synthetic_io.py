"""Writing synthetic sequences in the Replica layout: the ground-truth readers round-trip, and the
``replica`` source reads a ``gsg synth`` output back frame-exact."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from test_sources_replica import same_objects

from gsg_core.cli.main import main
from gsg_core.errors import ConfigError, SourceError
from gsg_core.evaluation.retrieval import load_queries
from gsg_core.ground_truth import (
    SceneChange,
    SceneGroundTruth,
    SceneObject,
    SemanticPoints,
    make_queries,
)
from gsg_core.io.replica import (
    DEPTH_SCALE,
    read_changes_json,
    read_ground_truth,
    read_objects_json,
    read_semantic_points,
    read_traj,
    write_changes_json,
    write_objects_json,
    write_queries_jsonl,
    write_semantic_points,
)
from gsg_core.io.synth import make_source, synthesize
from gsg_core.registry import default_registry

OPTS = {"preset": "small", "seed": 2, "frames": 5, "width": 128, "height": 96}


def _jpeg(rgb: np.ndarray) -> np.ndarray:
    params = [
        cv2.IMWRITE_JPEG_QUALITY,
        95,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
    ]
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), params)
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("syn")
    res = synthesize(OPTS, root / "a", root / "b", {"disappear": 1, "relocate": 1, "appear": 1})
    return root, res


def test_readers_round_trip(tmp_path):
    objs = [
        SceneObject(1, "table", "Asset", None, [0, 0, 0.4], [-0.5, -0.4, 0], [0.5, 0.4, 0.8]),
        SceneObject(
            2, "cup", "Ordinary", 1, [0.1, 0.0, 0.85], [0.05, -0.05, 0.8], [0.15, 0.05, 0.9]
        ),
    ]
    write_objects_json(tmp_path / "o.json", objs)
    back = read_objects_json(tmp_path / "o.json")
    assert [(o.id, o.label, o.category, o.parent) for o in back] == [
        (1, "table", "Asset", None),
        (2, "cup", "Ordinary", 1),
    ]
    np.testing.assert_array_equal(back[1].bbox_max, objs[1].bbox_max)
    ch = [
        SceneChange("disappear", 2, "cup", [0.1, 0, 0.85], None),
        SceneChange("appear", 3, "book", None, [1, 2, 3]),
    ]
    write_changes_json(tmp_path / "c.json", ch)
    cb = read_changes_json(tmp_path / "c.json")
    assert [(c.type, c.object_id, c.after_center is None) for c in cb] == [
        ("disappear", 2, True),
        ("appear", 3, False),
    ]
    sp = SemanticPoints(
        np.random.default_rng(0).random((10, 3)),
        np.arange(10) % 3,
        np.arange(10) % 2,
        ["background", "cup"],
    )
    write_semantic_points(tmp_path / "s.npz", sp)
    sb = read_semantic_points(tmp_path / "s.npz")
    np.testing.assert_array_equal(sb.points, sp.points)
    assert sb.object_ids.dtype == np.int32 and sb.class_names == ["background", "cup"]
    qs = make_queries(SceneGroundTruth(objs))
    made = [(q.query, q.type, q.targets) for q in qs]
    assert ("the cup on the table", "hierarchical", [2]) in made
    assert ("the table", "simple", [1]) in made
    write_queries_jsonl(tmp_path / "q.jsonl", qs)
    back = load_queries(tmp_path / "q.jsonl")  # what gsg eval retrieval reads
    assert [(q.query, q.type, list(q.targets), q.line) for q in back] == [
        (q.query, q.type, q.targets, k) for k, q in enumerate(qs, 1)
    ]


def test_malformed_files_name_the_file(tmp_path):
    (tmp_path / "o.json").write_text('{"3": {"label": "cup"}}')
    with pytest.raises(SourceError, match="o.json.*'3'"):
        read_objects_json(tmp_path / "o.json")
    (tmp_path / "c.json").write_text('[{"type": "vanish", "object_id": 1, "label": "x"}]')
    with pytest.raises(Exception, match="vanish"):
        read_changes_json(tmp_path / "c.json")
    with pytest.raises(SourceError, match="not found"):
        read_semantic_points(tmp_path / "nope.npz")


def test_layout_on_disk(written):
    root, res = written
    a, b = root / "a", root / "b"
    assert res.before.frames == 5 and res.after.frames == 5
    for d in (a, b):
        for i in range(5):
            assert (d / "results" / f"frame{i:06d}.jpg").is_file()
            assert (d / "results" / f"depth{i:06d}.png").is_file()
            assert (d / "instances" / f"inst{i:06d}.png").is_file()
        assert (d / "gt" / "semantic_points.npz").is_file() and (d / "queries.jsonl").is_file()
    cam = json.loads((a / "cam_params.json").read_text())["camera"]
    assert cam == {
        "w": 128,
        "h": 96,
        "fx": 0.85 * 128,
        "fy": 0.85 * 128,
        "cx": 64.0,
        "cy": 48.0,
        "scale": 6553.5,
    }
    depth = cv2.imread(str(a / "results" / "depth000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (96, 128)
    assert not (a / "gt" / "changes.json").exists()
    changes = read_changes_json(b / "gt" / "changes.json")
    assert sorted(c.type for c in changes) == ["appear", "disappear", "relocate"]
    gt = read_ground_truth(b)
    ids = {o.id for o in gt.objects}
    assert all((c.object_id in ids) == (c.type != "disappear") for c in changes)
    for q in load_queries(a / "queries.jsonl"):
        assert q.targets and q.type in ("hierarchical", "simple")


def test_written_sequence_matches_the_streamed_frames(written):
    root, _ = written
    src = make_source(OPTS)
    traj = read_traj(root / "a" / "traj.txt")
    for i, f in enumerate(src):
        np.testing.assert_array_equal(traj[i], f.gt_pose)  # exact
        d = (
            cv2.imread(str(root / "a" / "results" / f"depth{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            / DEPTH_SCALE
        )
        assert np.abs(d - f.depth).max() <= 0.5 / DEPTH_SCALE + 1e-7
        inst = cv2.imread(str(root / "a" / "instances" / f"inst{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(inst, f.instance_ids)
        rgb = cv2.imread(str(root / "a" / "results" / f"frame{i:06d}.jpg"))[:, :, ::-1]
        np.testing.assert_array_equal(rgb, _jpeg(f.rgb))


def test_replica_source_reads_synth_output_frame_exact(written):
    if "replica" not in default_registry().names("source"):
        pytest.skip("the replica source plugin is not installed")
    root, _ = written
    for sub, visit in (("a", "before"), ("b", "after")):
        opts = (
            {**OPTS, "visit": visit, "disappear": 1, "relocate": 1, "appear": 1}
            if visit == "after"
            else OPTS
        )
        syn = make_source(opts)
        rep = make_source({"path": str(root / sub)}, name="replica")
        assert len(rep) == len(syn) == 5
        assert rep.camera == syn.camera
        for fr, fs in zip(rep, syn, strict=True):
            assert np.abs(fr.depth - fs.depth).max() <= 0.5 / DEPTH_SCALE + 1e-6
            err = np.abs(fr.rgb.astype(int) - fs.rgb)
            assert err.mean() < 3.0 and 10 * np.log10(255**2 / (err**2).mean()) > 35.0
            np.testing.assert_allclose(fr.pose, fs.gt_pose, atol=1e-12)
            np.testing.assert_array_equal(fr.instance_ids, fs.instance_ids)
            assert fr.instance_labels == fs.instance_labels
        # the ground truth read back through the replica source is the synthetic source's
        gr, gs = rep.ground_truth(), syn.ground_truth()
        assert same_objects(gr.objects, gs.objects) and gr.support == gs.support
        for f in ("points", "object_ids", "labels"):
            np.testing.assert_array_equal(getattr(gr.semantic, f), getattr(gs.semantic, f))
        assert gr.semantic.class_names == gs.semantic.class_names
        assert [(c.type, c.object_id, c.label) for c in gr.changes] == [
            (c.type, c.object_id, c.label) for c in gs.changes
        ]
        for cr, cs in zip(gr.changes, gs.changes, strict=True):
            for f in ("before_center", "after_center"):
                a, b = getattr(cr, f), getattr(cs, f)
                assert (a is None and b is None) or np.array_equal(a, b)


def test_gsg_synth_cli(tmp_path, capsys):
    rc = main(
        [
            "-q",
            "synth",
            "--preset",
            "small",
            "--seed",
            "1",
            "--frames",
            "2",
            "--width",
            "48",
            "--height",
            "36",
            "--out",
            str(tmp_path / "x"),
            "--set",
            "depth_noise=true",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sequences"][0]["frames"] == 2 and out["sequences"][0]["objects"] > 5
    assert (
        main(["-q", "synth", "--out", str(tmp_path / "y"), "--disappear", "1"]) == 2
    )  # needs --changed-out
    assert main(["-q", "synth", "--out", str(tmp_path / "y"), "--set", "colour=red"]) == 2


def test_synthesize_rejects_unknown_edits(tmp_path):
    with pytest.raises(ConfigError):
        synthesize(OPTS, tmp_path / "a", tmp_path / "b", {"explode": 1})


def test_gsg_bench_synth_json(capsys):
    rc = main(
        [
            "-q",
            "bench",
            "synth",
            "--frames",
            "3",
            "--width",
            "64",
            "--height",
            "48",
            "--preset",
            "small",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 3 and out["seconds"] > 0 and out["frames_per_s"] > 0
    assert out["target_s"] == pytest.approx(30.0 * 3 * 64 * 48 / (120 * 320 * 240))
