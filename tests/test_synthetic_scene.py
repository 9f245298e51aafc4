"""Synthetic scenes: presets, determinism, the source contract, sensor realism, scripted edits,
ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from gsg_core.config import from_dict
from gsg_core.errors import ConfigError
from gsg_core.interfaces import FrameSource
from gsg_core.registry import default_registry
from gsg_core.types import PoseSource
from gsg_plugins.sources.synthetic import SyntheticConfig, SyntheticSource
from gsg_plugins.sources.synthetic.layout import build_scene
from gsg_plugins.sources.synthetic.objects import ASSET_LABELS, CLASS_NAMES

SMALL = dict(preset="small", frames=6, width=80, height=60)


def _src(**kw) -> SyntheticSource:
    return SyntheticSource(SyntheticConfig(**{**SMALL, **kw}))


@pytest.mark.parametrize("seed", range(8))
def test_medium_preset_object_counts(seed):
    sc = build_scene("medium", seed)
    cats = [o.category for o in sc.objects.values()]
    big = cats.count("Asset") + cats.count("Standalone")
    assert 8 <= big <= 15
    assert 10 <= cats.count("Ordinary") <= 25
    assert sorted(sc.objects) == list(range(1, len(sc.objects) + 1))


def test_small_and_large_presets_scale():
    small, large = build_scene("small", 0), build_scene("large", 0)
    assert len(small.objects) < len(build_scene("medium", 0).objects) < len(large.objects)
    assert np.prod(small.room.size[:2]) < np.prod(large.room.size[:2])


@pytest.mark.parametrize("seed", range(4))
def test_ordinary_objects_stand_on_their_parent_assets(seed):
    sc = build_scene("medium", seed)
    for o in sc.objects.values():
        if o.category != "Ordinary":
            assert o.parent is None
            continue
        parent = sc.objects[o.parent]
        assert parent.label in ASSET_LABELS
        surface_z = [parent.position[2] + s.z for s in parent.shape.surfaces]
        assert min(abs(o.bbox()[0][2] - z) for z in surface_z) < 0.025
        plo, phi = parent.bbox()
        c = o.position[:2]
        assert np.all(c >= plo[:2] - 1e-6) and np.all(c <= phi[:2] + 1e-6)


def test_objects_do_not_overlap_and_stay_in_the_room():
    sc = build_scene("medium", 1)
    objs = list(sc.objects.values())
    lo_r, hi_r = sc.room.lo, sc.room.hi
    for i, a in enumerate(objs):
        alo, ahi = a.bbox()
        assert np.all(alo[:2] >= lo_r[:2] - 1e-6) and np.all(ahi <= hi_r + 1e-6)
        for b in objs[i + 1 :]:
            if a.parent == b.id or b.parent == a.id:
                continue
            blo, bhi = b.bbox()
            assert not (np.all(alo < bhi) and np.all(blo < ahi)), (a.label, b.label)


def test_same_seed_same_frames_different_seed_different():
    a, b, c = _src(seed=4), _src(seed=4), _src(seed=5)
    for i in (0, 3):
        fa, fb, fc = a.frame(i), b.frame(i), c.frame(i)
        assert np.array_equal(fa.rgb, fb.rgb) and np.array_equal(fa.depth, fb.depth)
        assert np.array_equal(fa.instance_ids, fb.instance_ids) and np.array_equal(fa.pose, fb.pose)
        assert not np.array_equal(fa.rgb, fc.rgb)
    assert [o.label for o in a.ground_truth().objects] == [
        o.label for o in b.ground_truth().objects
    ]


def test_source_contract_and_registry():
    reg = default_registry()
    spec = reg.get("source", "synthetic")
    src = reg.create("source", "synthetic", from_dict(spec.config_cls, dict(SMALL), "source"))
    assert isinstance(src, FrameSource)
    frames = list(src)
    assert len(frames) == len(src) == 6
    f = frames[2]
    assert f.rgb.shape == (60, 80, 3) and f.depth.dtype == np.float32
    assert f.pose_source is PoseSource.GROUND_TRUTH and np.array_equal(f.pose, f.gt_pose)
    assert f.instance_ids.dtype == np.int32 and f.instance_ids.shape == (60, 80)
    assert f.camera == src.camera and f.camera.fx == pytest.approx(0.85 * 80)
    present = set(np.unique(f.instance_ids).tolist()) - {0}
    assert present <= set(f.instance_labels)
    assert f.timestamp == pytest.approx(2 / 30.0)
    heights = src.true_poses()[:, 2, 3]
    assert heights.min() >= 1.2 - 1e-9 and heights.max() <= 1.7 + 1e-9


def test_bad_config_is_a_config_error():
    with pytest.raises(ConfigError):
        SyntheticConfig(frames=0)
    with pytest.raises(ConfigError):
        SyntheticConfig(disappear=-1)
    with pytest.raises(ConfigError, match="antialias"):
        SyntheticConfig(antialias=0)
    with pytest.raises(ConfigError, match="workers"):
        SyntheticConfig(workers=0)
    with pytest.raises(ConfigError):
        from_dict(SyntheticConfig, {"preset": "huge"}, "source")


def test_depth_noise_holes_and_pose_noise():
    clean, noisy = (
        _src(seed=2),
        _src(
            seed=2,
            depth_noise=True,
            depth_holes=True,
            max_depth=2.5,
            pose_noise=True,
            pose_drift=0.04,
        ),
    )
    fc, fn = clean.frame(4), noisy.frame(4)
    valid = fn.depth > 0
    assert np.all(fn.depth[clean.frame(4).depth > 2.5] == 0)
    err = (fn.depth - fc.depth)[valid]
    assert 0.0005 < np.std(err) < 0.05
    assert np.array_equal(fn.rgb, fc.rgb) and np.array_equal(fn.instance_ids, fc.instance_ids)
    assert fn.pose_source is PoseSource.ODOMETRY
    assert np.array_equal(fn.gt_pose, fc.pose)
    drift = np.linalg.norm(
        np.stack([noisy.frame(i).pose[:3, 3] - noisy.frame(i).gt_pose[:3, 3] for i in range(6)]),
        axis=1,
    )
    assert np.sqrt((drift**2).mean()) == pytest.approx(0.04, rel=0.35)


def test_edits_disappear_relocate_appear_and_move_assets():
    kw = dict(preset="medium", seed=3, frames=8, width=80, height=60)
    before = SyntheticSource(SyntheticConfig(**kw))
    after = SyntheticSource(
        SyntheticConfig(**kw, visit="after", disappear=2, relocate=2, appear=2, move_assets=1)
    )
    b, a = before.scene.objects, after.scene.objects
    kinds = [c.type for c in after.changes]
    assert kinds.count("disappear") == 2 and kinds.count("appear") == 2
    ids_changed = [c.object_id for c in after.changes]
    assert len(ids_changed) == len(set(ids_changed))  # one edit per object
    for c in after.changes:
        if c.type == "disappear":
            assert c.object_id in b and c.object_id not in a and c.after_center is None
            for i in range(len(after)):
                assert not np.any(after.frame(i).instance_ids == c.object_id)
        elif c.type == "appear":
            assert c.object_id not in b and c.object_id > max(b) and c.before_center is None
        else:
            assert np.linalg.norm(c.after_center - c.before_center) >= 0.3
    # the moved asset carried its contents: every child keeps its pose relative to the asset
    moved_assets = [
        c.object_id
        for c in after.changes
        if c.type == "relocate" and a[c.object_id].category == "Asset"
    ]
    assert len(moved_assets) == 1
    asset = moved_assets[0]
    for child in (o for o in b.values() if o.parent == asset):
        assert child.id in ids_changed

        def rel(scene_objs, oid):
            p, o = scene_objs[asset], scene_objs[oid]
            c, s = np.cos(-p.yaw), np.sin(-p.yaw)
            d = o.position - p.position
            return np.array(
                [c * d[0] - s * d[1], s * d[0] + c * d[1], d[2], (o.yaw - p.yaw) % (2 * np.pi)]
            )

        np.testing.assert_allclose(rel(a, child.id), rel(b, child.id), atol=1e-9)
    # relocated small objects: on an asset of the after scene, and (mostly) a different one
    reloc = [
        c.object_id
        for c in after.changes
        if c.type == "relocate"
        and a[c.object_id].category == "Ordinary"
        and b[c.object_id].parent != asset
    ]
    assert len(reloc) == 2
    for oid in reloc:
        assert a[oid].parent in a and a[a[oid].parent].label in ASSET_LABELS
    # unaffected objects are exactly where they were
    for oid, o in b.items():
        if oid not in ids_changed:
            assert np.array_equal(a[oid].position, o.position) and a[oid].yaw == o.yaw
    # the second visit is a new trajectory of the same room
    assert not np.allclose(after.true_poses(), before.true_poses())
    assert np.array_equal(after.scene.room.size, before.scene.room.size)


def test_added_objects_never_share_the_material_of_an_edited_one():
    from gsg_plugins.sources.synthetic.edits import same_material
    from gsg_plugins.sources.synthetic.layout import new_ordinary

    rng = np.random.default_rng(0)
    scene = SyntheticSource(SyntheticConfig(preset="small", seed=0, frames=2)).scene
    boxes = [new_ordinary(scene, rng, "box") for _ in range(40)]
    card = [o for o in boxes if o.shape.parts[0].texture.kind == "cardboard"]
    other = [o for o in boxes if o.shape.parts[0].texture.kind != "cardboard"]
    assert len(card) >= 2 and other
    assert same_material(card[0], card[1])  # one material, other noise seed and size
    assert not same_material(card[0], other[0])
    assert not same_material(card[0], new_ordinary(scene, rng, "book"))
    # benchmark scene 0 drew a cardboard box to add while another one was removed
    kw = dict(preset="small", seed=0, frames=2, visit="after", disappear=3, relocate=3, appear=2)
    src = SyntheticSource(SyntheticConfig(**kw, move_assets=1))
    before = src.scene_before.objects
    edited = [before[c.object_id] for c in src.changes if c.type != "appear"]
    added = [src.scene.objects[c.object_id] for c in src.changes if c.type == "appear"]
    assert len(added) == 2
    assert not any(same_material(a, e) for a in added for e in edited)


def test_visit_both_streams_two_visits():
    src = _src(seed=1, visit="both", disappear=1)
    assert len(src) == 12
    assert src.frame(6).index == 6 and "after" in src.frame(6).name
    assert len(src.ground_truth().changes) == 1


def test_ground_truth_objects_support_and_points():
    src = _src(seed=0)
    gt = src.ground_truth()
    by = gt.by_id()
    assert {(s.child, s.parent) for s in gt.support} == {
        (o.id, o.parent) for o in gt.objects if o.parent
    }
    for o in gt.objects:
        assert np.all(o.bbox_min <= o.center) and np.all(o.center <= o.bbox_max)
    sp = gt.semantic
    assert sp.class_names == list(CLASS_NAMES) and sp.class_names[0] == "background"
    assert len(sp.points) > 1000
    assert np.all(sp.labels[sp.object_ids == 0] == 0)
    for oid in np.unique(sp.object_ids):
        if oid == 0:
            continue
        o = by[int(oid)]
        sel = sp.object_ids == oid
        assert np.all(sp.labels[sel] == CLASS_NAMES.index(o.label))
        pts = sp.points[sel]
        assert np.all(pts >= o.bbox_min - 1e-4) and np.all(pts <= o.bbox_max + 1e-4)
    # every kept point is seen: it reprojects onto its own id in some frame
    rng = np.random.default_rng(0)
    sample = rng.choice(len(sp.points), 200, replace=False)
    K = src.camera.K
    seen = np.zeros(len(sample), bool)
    for i in range(len(src)):
        f = src.frame(i)
        Tcw = np.linalg.inv(f.gt_pose)
        pc = sp.points[sample] @ Tcw[:3, :3].T + Tcw[:3, 3]
        z = np.maximum(pc[:, 2], 1e-6)
        u = np.floor(K[0, 0] * pc[:, 0] / z + K[0, 2]).astype(int)
        v = np.floor(K[1, 1] * pc[:, 1] / z + K[1, 2]).astype(int)
        ok = (pc[:, 2] > 0.05) & (u >= 0) & (u < 80) & (v >= 0) & (v < 60)
        ok[ok] &= np.abs(f.depth[v[ok], u[ok]] - pc[ok, 2]) < 0.02 + 0.01 * pc[ok, 2]
        seen |= ok
    assert seen.mean() > 0.97


@pytest.mark.parametrize("visit", ["before", "after"])
def test_trajectory_sees_every_object_from_several_views_and_stays_clear(visit):
    src = SyntheticSource(
        SyntheticConfig(
            preset="medium",
            seed=1,
            frames=80,
            width=160,
            height=120,
            visit=visit,
            disappear=2,
            relocate=2,
            appear=2,
            move_assets=1,
        )
    )
    objs = src.scene.objects
    views = {oid: 0 for oid in objs}
    for i in range(len(src)):
        ids, counts = np.unique(src.render(i).ids, return_counts=True)
        for oid, c in zip(ids.tolist(), counts.tolist(), strict=True):
            if oid and c >= 25:  # 100 px at 320x240
                views[oid] += 1
    assert min(views.values()) >= 2, {objs[k].label: v for k, v in views.items() if v < 2}
    assert np.median(list(views.values())) >= 8
    # the camera is never inside or within 10 cm of an object
    cams = src.true_poses()[:, :3, 3]
    for p in src.scene.primitives():
        if p.obj_id:
            assert not p.contains(cams, margin=-0.10).any(), objs[p.obj_id].label
