"""Feature-driven membership (gsg_core.mapping.membership) on hand-made features and maps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gsg_core.codebook import instance_feature
from gsg_core.errors import ConfigError, ShapeError
from gsg_core.gaussians import Gaussians, ObjectTable
from gsg_core.mapping.membership import MembershipConfig, MembershipTracker, membership_step


def _code(i: int) -> torch.Tensor:
    return instance_feature(torch.tensor([i]))[0]


def _mix(a: int, b: int, t: float) -> torch.Tensor:
    """The point t of the way from code a to code b."""
    return (1 - t) * _code(a) + t * _code(b)


def _step(feats, ids, streak=None, cand=(0, 1, 2, 3), **kw):
    f = torch.stack(feats)
    ids = torch.tensor(ids, dtype=torch.int64)
    s = torch.zeros(len(ids), dtype=torch.int32) if streak is None else torch.tensor(streak)
    kw = {"margin": 0.1, "patience": 1, **kw}
    return membership_step(f, ids, s, torch.tensor(cand), **kw)


def test_a_feature_at_another_objects_code_moves_there_and_one_at_its_own_stays():
    r = _step([_code(2), _code(1), _mix(1, 3, 0.3), _code(0)], [1, 1, 1, 2])
    assert r.object_ids.tolist() == [2, 1, 1, 0]  # the last: a black feature joins background
    assert not r.prune.any()
    assert r.streak.tolist() == [0, 0, 0, 0]


def test_the_margin_is_a_distance_and_near_equal_codes_never_exchange():
    d12 = float((_code(1) - _code(2)).norm())
    # t of the way from code 1 to code 2: |f - e_1| - |f - e_2| = (2t - 1) |e_1 - e_2|
    t = 0.5 + 0.5 * 0.1 / d12 + 0.01  # just past the margin 0.1
    assert _step([_mix(1, 2, t)], [1], margin=0.1).object_ids.tolist() == [2]
    assert _step([_mix(1, 2, t)], [1], margin=0.2).object_ids.tolist() == [1]
    # codes 1 and 28 are 0.098 apart: even a feature exactly at code 28 stays with object 1
    assert float((_code(1) - _code(28)).norm()) < 0.1
    assert _step([_code(28)], [1], cand=(0, 1, 28), margin=0.1).object_ids.tolist() == [1]


def test_only_candidates_of_the_view_are_considered():
    r = _step([_code(3)], [1], cand=(0, 1, 2))  # object 3 not in the checked views
    assert r.object_ids.tolist() == [1]


def test_a_feature_that_matches_no_object_is_pruned():
    far = torch.tensor([1.0, 1.0, 1.0])  # white: far from codes 0..3
    d = min(float((far - _code(i)).norm()) for i in range(4))
    assert d > 0.3
    r = _step([far, _code(2)], [1, 1], match_radius=0.3)
    assert r.prune.tolist() == [True, False]
    assert r.object_ids.tolist() == [1, 2]  # a pruned one keeps its id
    assert not _step([far], [1], match_radius=0.0).prune.any()  # 0: never prune
    assert not _step([far], [1], match_radius=d + 0.01).prune.any()


def test_hysteresis_needs_patience_consecutive_checks_and_an_agreement_resets():
    ids, streak = torch.tensor([1]), torch.zeros(1, dtype=torch.int32)
    cand = torch.tensor([0, 1, 2])
    seq = [_code(2), _code(2), _code(1), _code(2), _code(2), _code(2)]
    got = []
    for f in seq:
        r = membership_step(f[None], ids, streak, cand, margin=0.2, patience=3)
        ids, streak = r.object_ids, r.streak
        got.append((int(ids[0]), int(streak[0])))
    # two disagreeing checks, an agreeing one resets, then three in a row change the object
    assert got == [(1, 1), (1, 2), (1, 0), (1, 1), (1, 2), (2, 0)]


def test_inputs_are_not_modified_and_shapes_are_checked():
    f = torch.stack([_code(2)])
    ids = torch.tensor([1])
    s = torch.tensor([5], dtype=torch.int32)
    membership_step(f, ids, s, torch.tensor([1, 2]), margin=0.2, patience=3)
    assert ids.tolist() == [1] and s.tolist() == [5]
    with pytest.raises(ShapeError, match="features"):
        membership_step(f[:, :2], ids, s, torch.tensor([1]), margin=0.2, patience=1)


def test_config_checks():
    for kw in ({"margin": 0.0}, {"patience": 0}, {"match_radius": -1.0}):
        with pytest.raises(ConfigError, match="mapping.membership"):
            MembershipConfig(**kw)


def _gaussians(feats: list[torch.Tensor], ids: list[int]) -> Gaussians:
    n = len(ids)
    return Gaussians(torch.zeros(n, 3), torch.zeros(n), torch.zeros(n), torch.zeros(n, 3),
                     torch.stack(feats), torch.tensor(ids, dtype=torch.int64))  # fmt: skip


def test_tracker_keeps_counts_per_row_across_appends_and_prunes_and_removes_emptied_objects():
    objects = ObjectTable()
    a, b = objects.new_object(None, "cup").id, objects.new_object(None, "table").id
    cfg = MembershipConfig(enabled=True, patience=2)
    tr = MembershipTracker()
    img = [np.array([[0, a], [b, b]])]
    # row 0: object a with b's feature (disagrees); row 1: b, agrees, but the mapper prunes it
    g = _gaussians([_code(b), _code(b)], [a, b])
    keep = torch.tensor([True, False])
    g, keep = tr.update(g, objects, keep, torch.tensor([0, 1]), img, cfg)
    assert g.object_ids.tolist() == [a, b] and keep.tolist() == [True, False]
    assert tr.streak.tolist() == [1]  # the counts follow the rows kept
    # the mapper selects the kept rows and densification appends one: row 0 keeps its count
    g = g.select(keep).cat(_gaussians([_code(a)], [a]))
    g, keep = tr.update(g, objects, torch.ones(2, dtype=torch.bool), torch.tensor([0, 1]), img,
                        cfg)  # fmt: skip
    assert g.object_ids.tolist() == [b, a] and tr.streak.tolist() == [0, 0]
    assert a in objects  # row 1 still holds a
    # rows not the ones the tracker left (the change detector removed some): counts restart
    tr2 = MembershipTracker()
    one = torch.ones(1, dtype=torch.bool)
    tr2.update(_gaussians([_code(b)], [a]), objects, one, torch.tensor([0]), img, cfg)
    assert tr2.streak.tolist() == [1]
    g2, _ = tr2.update(_gaussians([_code(a)], [b]), objects, one, torch.tensor([0]), img, cfg)
    assert g2.object_ids.tolist() == [b] and tr2.streak.tolist() == [1]  # not 2: no change yet
    # the last Gaussian of an object moving away removes the object
    g3 = _gaussians([_code(b)], [a])
    tr3 = MembershipTracker()
    cfg1 = MembershipConfig(enabled=True, patience=1)
    g3, _ = tr3.update(g3, objects, torch.ones(1, dtype=torch.bool), torch.tensor([0]), img, cfg1)
    assert g3.object_ids.tolist() == [b] and a not in objects and b in objects


def test_tracker_prunes_through_keep_and_is_a_no_op_when_disabled():
    objects = ObjectTable()
    a = objects.new_object(None, "cup").id
    g = _gaussians([torch.ones(3), _code(a)], [a, a])
    keep = torch.tensor([True, True])
    rows = torch.tensor([0, 1])
    img = [np.array([[0, a]])]
    off = MembershipConfig()
    g_off, k_off = MembershipTracker().update(g, objects, keep, rows, img, off)
    assert g_off is g and k_off.tolist() == [True, True]
    on = MembershipConfig(enabled=True, patience=1, match_radius=0.3)
    g_on, k_on = MembershipTracker().update(g, objects, keep, rows, img, on)
    assert k_on.tolist() == [False, True] and keep.tolist() == [True, True]
    assert g_on.object_ids.tolist() == [a, a]


def test_bench_mapping_reports_the_ablation_on_a_tiny_run(tmp_path, capsys):
    import json

    from gsg_core.cli.main import main

    cmd = ["bench", "mapping", "--ablation-only",
           "--preset", "small", "--frames", "3", "--holdout-every", "3", "--train-every", "1",
           "--out", str(tmp_path), "--json",
           "--ablation-masks", "detector.mask_morph=1", "detector.split_prob=0.5"]  # fmt: skip
    for kv in ("source.width=32", "source.height=24", "source.antialias=1", "source.workers=1",
               "mapping.iterations_first=4", "mapping.iterations=2",
               "mapping.final_iterations=4", "mapping.prefetch_frames=0",
               "source.gt_point_spacing=0.1"):  # fmt: skip
        cmd += ["--set", kv]
    assert main(cmd) == 0
    rep = json.loads(capsys.readouterr().out)
    abl = rep["ablation"]
    assert abl["masks"] == ["detector.mask_morph=1", "detector.split_prob=0.5"]
    assert set(abl["runs"]) == {"feature_off", "feature_on", "feature_on_membership"}
    for r in abl["runs"].values():
        assert 0.0 <= r["miou"] <= 1.0 and 0.0 <= r["fmiou"] <= 1.0
        assert r["train_psnr_db"] > 5
    d = abl["delta_vs_feature_off"]["feature_on"]
    on, off = abl["runs"]["feature_on"], abl["runs"]["feature_off"]
    assert d["miou"] == pytest.approx(on["miou"] - off["miou"])
    assert rep["summary"]["ablation_feature_on_membership_fmiou"] == (
        abl["runs"]["feature_on_membership"]["fmiou"])  # fmt: skip
    cfg = (tmp_path / "ablation_feature_on_membership" / "config.yaml").read_text()
    assert "mask_morph: 1" in cfg and "enabled: true" in cfg
