"""Change-detection decisions on rendered and observed images, evidence over frames, the local
map update and the event stream."""

from __future__ import annotations

import json
from collections import Counter

import dynscene as ds
import numpy as np
import pytest
import torch

from gsg_core.dynamic.changes import (
    Appearance,
    Disappearance,
    EvidenceLog,
    ObjectEvidence,
    UpdateConfig,
    chroma_distance,
    colour_fields,
    delete_objects,
    erode,
    finalize_events,
    frustum_fractions,
    merge_moves,
    object_verdict,
    read_events,
    size_difference,
    write_events,
)
from gsg_core.gaussians import Gaussians, MapObject, ObjectTable
from gsg_core.mapping.mapper import MapState

OBJ_OUT = frozenset({"color", "depth", "silhouette"})


@pytest.fixture(scope="module")
def setup():
    """The map (room + boxes 1, 2) rendered at the true pose, whole and per object."""
    r = ds.renderer()
    room = ds.map_gaussians([ds.BOX1, ds.BOX2])
    pose = ds.true_pose()
    P = torch.tensor(pose, dtype=torch.float32)
    full = r.render(room, ds.CAMERA, P)
    alone = {
        i: r.render(room, ds.CAMERA, P, subset=room.object_ids == i, outputs=OBJ_OUT)
        for i in (1, 2)
    }
    return room, pose, full, alone


def verdict(setup, oid, rgb, depth, cfg=None):
    _, _, full, alone = setup
    o = alone[oid]
    return object_verdict(
        oid,
        o.color,
        o.depth,
        o.silhouette,
        full.depth,
        full.silhouette,
        rgb,
        depth,
        cfg or UpdateConfig(),
    )


def test_object_still_there_is_present(setup):
    rgb, depth, _ = ds.observe([ds.BOX1, ds.BOX2], setup[1])
    for oid in (1, 2):
        ev = verdict(setup, oid, rgb, depth)
        assert ev.verdict == "present", ev
        assert ev.ssim > 0.5 and ev.behind_fraction < 0.3


def test_vanished_object_is_changed_by_depth(setup):
    """Box 1 is gone: the sensor sees the wall/floor behind it, decimetres further away."""
    rgb, depth, _ = ds.observe([ds.BOX2], setup[1])
    ev = verdict(setup, 1, rgb, depth)
    assert ev.verdict == "changed" and ev.reason == "background seen behind"
    assert ev.behind_fraction > 0.8
    assert verdict(setup, 2, rgb, depth).verdict == "present"


def test_replaced_by_a_different_looking_object_is_changed_by_ssim(setup):
    """Same depth, another surface pattern (a fine checker) where box 1 was: SSIM decides."""
    rgb, depth, ids = ds.observe([ds.BOX1, ds.BOX2], setup[1])
    v, u = torch.meshgrid(torch.arange(rgb.shape[0]), torch.arange(rgb.shape[1]), indexing="ij")
    checker = (((u // 2) + (v // 2)) % 2).float()[..., None].expand(-1, -1, 3) * 0.9 + 0.05
    rgb2 = torch.where((ids == 1)[..., None], checker, rgb)
    ev = verdict(setup, 1, rgb2, depth)
    assert ev.verdict == "changed" and "SSIM" in ev.reason
    assert ev.ssim < 0.15
    assert ev.behind_fraction < 0.5  # depth alone would have said present


def test_an_object_moved_by_part_of_its_width_is_changed_by_its_vacated_region(setup):
    """Box 1 shifted sideways by 40 % of its width still covers most of its old mask (behind
    fraction under 0.5), but the strip it left is one solid region of background. SSIM is
    switched off to isolate the depth rules; the box is ~20 px wide in this small camera, so the
    region is eroded by 1 pixel, not 2."""
    moved = ds.Box(1, (0.55, 2.0, 0.25), (0.5, 0.4, 0.5), 21)
    rgb, depth, _ = ds.observe([moved, ds.BOX2], setup[1])
    no_ssim = UpdateConfig(change_threshold=-1.0, vacated_erosion=1)
    ev = verdict(setup, 1, rgb, depth, no_ssim)
    assert 0.2 < ev.behind_fraction < 0.5, ev
    assert ev.vacated_fraction > 0.2
    assert ev.verdict == "changed" and ev.reason == "part of its place is empty"
    off = verdict(setup, 1, rgb, depth, UpdateConfig(change_threshold=-1.0, vacated_fraction=0))
    assert off.verdict == "present"
    off = verdict(setup, 1, rgb, depth, UpdateConfig(change_threshold=-1.0, vacated_erosion=3))
    assert off.verdict == "present"
    assert verdict(setup, 2, rgb, depth, no_ssim).verdict == "present"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_pose_error_leaves_only_slivers_that_the_vacated_rule_ignores(setup, seed):
    """Observed from 1.5 cm / 0.3 degrees off the rendered pose, the boxes' silhouettes slide
    by about a pixel: some pixels see behind, but no solid region does (even eroded by 1 pixel
    only, as in the test above)."""
    rgb, depth, _ = ds.observe([ds.BOX1, ds.BOX2], ds.perturb(setup[1], 0.015, 0.3, seed))
    for oid in (1, 2):
        cfg = UpdateConfig(change_threshold=-1.0, vacated_erosion=1)
        ev = verdict(setup, oid, rgb, depth, cfg)
        assert ev.behind_fraction > 0.04, ev  # the slivers are there (5-18 % of the mask)
        assert ev.verdict == "present", ev
        assert ev.vacated_fraction < 0.05


def test_something_new_in_front_gives_no_verdict(setup):
    board = ds.Box(3, (0.35, 1.2, 0.4), (0.7, 0.1, 0.9), 5)
    rgb, depth, _ = ds.observe([ds.BOX1, ds.BOX2, board], setup[1])
    ev = verdict(setup, 1, rgb, depth)
    assert ev.verdict == "occluded" and ev.front_fraction > 0.5


def test_a_flat_surface_replaced_by_one_of_another_colour_is_changed_by_colour():
    """A flat grey object where the sensor now sees a flat light-green surface at the same depth (a
    laptop taken off a seat): SSIM stays at 0.4, well above 0.15 (the means differ, neither has
    structure); the colour rule decides. Noise of 0.03 on the object's own colour stays present."""
    H, W = 24, 24
    sil = torch.zeros(H, W)
    sil[4:20, 4:20] = 1.0
    obj = sil[..., None] * torch.tensor([0.35, 0.35, 0.35])
    depth = torch.full((H, W), 2.0)
    other = torch.tensor([0.6, 0.75, 0.55]).expand(H, W, 3).clone()
    g = torch.Generator().manual_seed(0)
    same = (0.35 + 0.03 * torch.randn(H, W, 3, generator=g)).clamp(0, 1)
    same = torch.where(sil[..., None] > 0, same, other)

    def judge(rgb: torch.Tensor, **kw) -> object:
        cfg = UpdateConfig(min_pixels=10, **kw)
        return object_verdict(5, obj, sil * 2.0, sil, sil * 2.0, sil, rgb, depth, cfg)

    off = judge(other, color_fraction=0.0)
    assert off.verdict == "present" and off.ssim > 0.3 and off.color_fraction == 1.0
    on = judge(other)  # the default, 0.4
    assert on.verdict == "changed" and on.reason == "colour differs"
    kept = judge(same)
    assert kept.verdict == "present" and kept.color_fraction < 0.05


def test_occluded_by_the_map_gives_no_verdict():
    """An object hidden behind another mapped object is not judged (checked on rendered depth)."""
    H, W = 20, 20
    sil = torch.zeros(H, W)
    sil[5:15, 5:15] = 1.0
    obj_depth = sil * 3.0
    full_depth = torch.full((H, W), 1.0)  # the map renders something at 1 m in front
    full_sil = torch.ones(H, W)
    ev = object_verdict(
        7,
        torch.zeros(H, W, 3),
        obj_depth,
        sil,
        full_depth,
        full_sil,
        torch.zeros(H, W, 3),
        torch.full((H, W), 3.0),
        UpdateConfig(min_pixels=10),
    )
    assert ev.verdict == "occluded" and ev.reason == "occluded by the map"


def test_too_small_mask_gives_no_verdict():
    H, W = 20, 20
    sil = torch.zeros(H, W)
    sil[5:8, 5:8] = 1.0
    ev = object_verdict(
        7,
        torch.zeros(H, W, 3),
        sil * 2,
        sil,
        sil * 2,
        sil,
        torch.zeros(H, W, 3),
        torch.full((H, W), 5.0),
        UpdateConfig(),
    )
    assert ev.verdict == "unknown"


def test_one_bad_frame_deletes_nothing():
    log = EvidenceLog(evidence_frames=3)
    changed = ObjectEvidence(1, "changed")
    present = ObjectEvidence(1, "present")
    seq = [present, changed, present, present, changed, ObjectEvidence(1, "occluded"), present]
    assert not any(log.add(i, ev) for i, ev in enumerate(seq))
    # three 'changed' votes in a row (occluded/unknown frames in between do not break the streak)
    log2 = EvidenceLog(evidence_frames=3)
    seq2 = [changed, ObjectEvidence(1, "unknown"), changed, ObjectEvidence(1, "occluded"), changed]
    out = [log2.add(i, ev) for i, ev in enumerate(seq2)]
    assert out == [False, False, False, False, True]
    assert [v for _, v in log2.history[1]] == ["changed"] * 3


def test_frustum_fractions_against_a_loop():
    g = torch.Generator().manual_seed(0)
    ids = torch.randint(0, 6, (500,), generator=g)
    inside = torch.rand(500, generator=g) > 0.4
    got = frustum_fractions(inside, ids)
    for i in range(1, 6):
        sel = [k for k in range(500) if int(ids[k]) == i]
        assert got[i] == pytest.approx(sum(bool(inside[k]) for k in sel) / len(sel))
    assert 0 not in got


def test_erode_against_brute_force():
    g = torch.Generator().manual_seed(1)
    m = torch.rand(12, 15, generator=g) > 0.3
    e = erode(m, 1)
    for y in range(12):
        for x in range(15):
            # outside the image counts as inside the mask: the image border is no object border
            nb = [
                m[yy, xx] if 0 <= yy < 12 and 0 <= xx < 15 else True
                for yy in range(y - 1, y + 2)
                for xx in range(x - 1, x + 2)
            ]
            assert bool(e[y, x]) == all(bool(b) for b in nb)


def _table(labels: dict[int, str]) -> ObjectTable:
    t = ObjectTable(feature_dim=2)
    for i, lab in labels.items():
        t.objects[i] = MapObject(i, np.array([1.0, 0.0], np.float32), 1, Counter({lab: 1}))
    t.next_id = max(labels) + 1
    return t


def test_geometry_an_update_added_to_a_deleted_object_becomes_a_new_object():
    """keep_new_geometry: object 3 has 10 loaded Gaussians at x = 0 and 10 that the update added
    at x = 0.6 (its new place). Deleting it removes the loaded ones only; the added ones form a
    new sofa with the observations 3 gained during the update. Not within one run
    (frozen_rows 0), not below min_object_gaussians, not when switched off."""
    from gsg_core.dynamic.changes import ChangeDetector

    def setup():
        g = _gaussians_at({3: (0.0, 0.0, 0.5), 4: (2.0, 0.0, 0.5)})
        g = g.cat(_gaussians_at({3: (0.6, 0.0, 0.5)}))
        table = _table({3: "sofa", 4: "lamp"})
        table[3].n_obs = 7
        return MapState(g, table, keyframes=[1], frozen_rows=20)

    state = setup()
    det = ChangeDetector(UpdateConfig(min_object_gaussians=5), renderer=None)
    det._first_obs = {3: 4, 4: 1}  # as recorded at the detector's first frame
    gone = det._delete([3], 7, 0.7, state, None)
    assert state.frozen_rows == 10 and gone[0].center == pytest.approx([0.0, 0.0, 0.5], abs=1e-6)
    assert sorted(state.objects.ids()) == [4, 5] and len(state.gaussians) == 20
    new = state.objects[5]
    assert new.label == "sofa" and new.n_obs == 3
    ids = state.gaussians.object_ids
    assert torch.allclose(state.gaussians.means[ids == 5].mean(0), torch.tensor([0.6, 0.0, 0.5]))
    assert torch.equal(ids[:10], torch.full((10,), 4))  # the loaded lamp, untouched and first
    for cfg, frozen in ((UpdateConfig(min_object_gaussians=5, keep_new_geometry=False), 20),
                        (UpdateConfig(min_object_gaussians=11), 20),
                        (UpdateConfig(min_object_gaussians=5), 0)):  # fmt: skip
        state = setup()
        state.frozen_rows = frozen
        ChangeDetector(cfg, renderer=None)._delete([3], 7, 0.7, state, None)
        assert state.objects.ids() == [4] and len(state.gaussians) == 10


def test_delete_objects_leaves_every_other_gaussian_untouched():
    g = ds.map_gaussians([ds.BOX1, ds.BOX2], step=0.3, box_step=0.1)
    table = _table({1: "box", 2: "box"})
    before = g.select(g.object_ids != 1)
    after = delete_objects(g, table, [1])
    assert 1 not in table and 2 in table
    for name in ("means", "log_radii", "opacity_logits", "colors", "features", "object_ids"):
        assert torch.equal(getattr(after, name), getattr(before, name))


def _gaussians_at(centers: dict[int, tuple[float, float, float]]) -> Gaussians:
    pts, ids = [], []
    for i, c in centers.items():
        pts.append(np.asarray(c)[None] + np.linspace(-0.05, 0.05, 10)[:, None])
        ids.append(np.full(10, i))
    n = 10 * len(centers)
    return Gaussians(
        torch.tensor(np.concatenate(pts), dtype=torch.float32),
        torch.zeros(n),
        torch.zeros(n),
        torch.zeros(n, 3),
        torch.zeros(n, 3),
        torch.tensor(np.concatenate(ids)),
    )


def test_merge_moves_pairs_same_label_and_similar_feature():
    f = np.array([1.0, 0.0])
    gone = [
        Disappearance(1, "cup", np.zeros(3), f, 3, 0.3),
        Disappearance(2, "book", np.ones(3), f, 4, 0.4),
    ]
    new = [
        Appearance(9, "book", np.ones(3) * 2, np.array([0.0, 1.0]), 5, 0.5),  # dissimilar
        Appearance(8, "cup", np.array([1.0, 0, 0]), np.array([0.99, 0.1]), 2, 0.2),
        Appearance(7, "cup", np.array([3.0, 0, 0]), np.array([0.99, 0.1]), 6, 0.6),
    ]
    pairs, lone_g, lone_a = merge_moves(gone, new, 0.9)
    assert [(p[0].object_id, p[1].object_id) for p in pairs] == [(1, 8)]  # nearer of 8 and 7
    assert [d.object_id for d in lone_g] == [2]
    assert sorted(a.object_id for a in lone_a) == [7, 9]


def test_merge_moves_identical_features_prefers_the_same_size():
    f = np.array([1.0, 0.0])  # label-only features: every box looks the same
    big, small = np.array([0.4, 0.3, 0.3]), np.array([0.1, 0.1, 0.08])
    gone = [
        Disappearance(1, "box", np.zeros(3), f, 3, 0.3, size=big),
        Disappearance(2, "box", np.array([0.2, 0, 0]), f, 4, 0.4, size=small),
    ]
    new = [  # the small box landed next to where the big one was, the big one far away
        Appearance(8, "box", np.array([0.1, 0, 0]), f, 5, 0.5, size=small[[2, 0, 1]]),
        Appearance(7, "box", np.array([3.0, 0, 0]), f, 6, 0.6, size=big * 0.9),
    ]
    pairs, lone_g, lone_a = merge_moves(gone, new, 0.9)
    assert sorted((p[0].object_id, p[1].object_id) for p in pairs) == [(1, 7), (2, 8)]
    assert lone_g == [] and lone_a == []
    assert size_difference(big, big[::-1]) == 0.0
    assert abs(size_difference(big, 2 * big) - np.log(2)) < 1e-12
    assert size_difference(None, big) == 0.0


def test_merge_moves_uses_the_colour_of_same_label_objects():
    f = np.array([1.0, 0.0])  # label-only features
    green, blue = np.array([0.31, 0.41, 0.29]), np.array([0.40, 0.28, 0.63])
    gone = [Disappearance(1, "box", np.zeros(3), f, 3, 0.3, color=green),
            Disappearance(2, "book", np.zeros(3), f, 3, 0.3, color=green)]  # fmt: skip
    new = [  # a reddish box next to where box 1 was, box 1 itself (darker: new lighting) far away
        Appearance(8, "box", np.array([0.1, 0, 0]), f, 5, 0.5, color=np.array([0.51, 0.41, 0.29])),
        Appearance(7, "box", np.array([3.0, 0, 0]), f, 6, 0.6, color=green * 0.8),
        Appearance(9, "book", np.zeros(3), f, 6, 0.6, color=blue),  # another book, not book 2
    ]
    pairs, lone_g, lone_a = merge_moves(gone, new, 0.9, max_chroma=0.08)
    assert [(p[0].object_id, p[1].object_id) for p in pairs] == [(1, 7)]
    assert [d.object_id for d in lone_g] == [2] and sorted(a.object_id for a in lone_a) == [8, 9]
    assert chroma_distance(green, green * 0.5) < 1e-12 and chroma_distance(None, green) == 0.0
    # without the colour rule the nearer box and the other book are taken
    pairs, _, _ = merge_moves(gone, new, 0.9)
    assert sorted((p[0].object_id, p[1].object_id) for p in pairs) == [(1, 7), (2, 9)]


def test_colour_histograms_and_brightness_tell_same_coloured_objects_apart():
    from gsg_core.dynamic.changes import brightness_ratio, histogram_distance, looks_alike
    from gsg_core.gaussians import object_brightness, object_chroma_histogram

    # object 1: half red, half green Gaussians; object 2: all of the mean colour (yellowish);
    # object 3: object 1 twice as bright
    red, green = torch.tensor([0.6, 0.1, 0.1]), torch.tensor([0.1, 0.6, 0.1])
    g = _gaussians_at({1: (0, 0, 0), 2: (1, 0, 0), 3: (2, 0, 0)})
    g.opacity_logits[:] = 5.0
    g.colors[:5], g.colors[5:10] = red, green
    g.colors[10:20] = (red + green) / 2
    g.colors[20:25], g.colors[25:30] = red / 2, green / 2
    h1, h2, h3 = (object_chroma_histogram(g, i) for i in (1, 2, 3))
    assert h1.shape == (64,) and h1.sum() == pytest.approx(1.0)
    assert histogram_distance(h1, h3) == pytest.approx(0.0, abs=1e-9)  # chromaticity only
    # disjoint histograms are as far apart as can be
    assert histogram_distance(h1, h2) == pytest.approx(1.0)
    assert histogram_distance(None, h1) == 0.0
    b1, b3 = object_brightness(g, 1), object_brightness(g, 3)
    assert b1 == pytest.approx(0.8 / 3, rel=1e-5) and brightness_ratio(b1, b3) == pytest.approx(2.0)
    f = np.array([1.0, 0.0])
    d1 = Disappearance(1, "book", np.zeros(3), f, 0, 0.0, **colour_fields(g, 1))
    a2 = Appearance(2, "book", np.zeros(3), f, 1, 0.1, **colour_fields(g, 2))
    a3 = Appearance(3, "book", np.zeros(3), f, 1, 0.1, **colour_fields(g, 3))
    # the mean colours agree (the chroma rule passes both); the histogram rule tells 2 apart,
    # the brightness rule 3
    assert looks_alike(d1, a2, max_chroma=0.08) and looks_alike(d1, a3, max_chroma=0.08)
    assert not looks_alike(d1, a2, max_histogram=0.5) and looks_alike(d1, a3, max_histogram=0.5)
    assert not looks_alike(d1, a3, max_brightness_ratio=1.7)
    pairs, _, _ = merge_moves([d1], [a2, a3], 0.9, 0.08, 0.5, 1.7)
    assert pairs == []


def test_merge_moves_noisy_sizes_of_one_size_fall_back_to_distance():
    f = np.array([1.0, 0.0])
    s = np.array([0.35, 0.25, 0.03])  # two laptops of one size, partly reconstructed
    gone = [
        Disappearance(1, "laptop", np.zeros(3), f, 3, 0.3, size=s),
        Disappearance(2, "laptop", np.array([5.0, 0, 0]), f, 4, 0.4, size=s),
    ]
    new = [
        Appearance(8, "laptop", np.array([0.3, 0, 0]), f, 5, 0.5, size=s * 1.3),
        Appearance(7, "laptop", np.array([5.2, 0, 0]), f, 6, 0.6, size=s * 0.8),
    ]
    pairs, _, _ = merge_moves(gone, new, 0.9)
    assert sorted((p[0].object_id, p[1].object_id) for p in pairs) == [(1, 8), (2, 7)]


def test_objects_on_a_moved_asset_move_with_it():
    # sofa 4 (with laptop 7 on it) went 0.6 m along -x; laptop 7 was never judged gone (it looks
    # like the seat it left) and another laptop, 15, really disappeared elsewhere
    shift = np.array([-0.6, 0.0, 0.0])
    g = _gaussians_at({7: (-0.4, 1.2, 0.5), 20: (-1.0, 1.25, 0.45), 21: (-1.02, 1.2, 0.52)})
    table = _table({7: "laptop", 20: "sofa", 21: "laptop"})
    f = np.array([1.0, 0.0], np.float32)
    gone = [
        Disappearance(4, "sofa", np.array([-0.4, 1.25, 0.45]), f, 5, 0.5, children=(7,)),
        Disappearance(15, "laptop", np.array([0.25, -0.2, 0.8]), f, 3, 0.3),
    ]
    new = [
        Appearance(20, "sofa", np.array([-0.4, 1.25, 0.45]) + shift, f, 8, 0.8),
        Appearance(21, "laptop", np.array([-1.02, 1.2, 0.52]), f, 9, 0.9),
    ]
    state = MapState(g, table, frozen_rows=10)
    events = finalize_events(gone, new, state, UpdateConfig())
    kinds = sorted((e.type, e.object_id) for e in events)
    # the new laptop is laptop 7's new place, not laptop 15's: 15 stays a disappearance
    assert kinds == [("disappeared", 15), ("moved", 4), ("moved", 7)]
    assert state.frozen_rows == 0  # laptop 7's old Gaussians (the first 10 rows) are gone
    ids = state.gaussians.object_ids
    assert int((ids == 7).sum()) == 10 and int((ids == 4).sum()) == 10 and len(ids) == 20
    laptop = next(e for e in events if e.object_id == 7)
    assert laptop.previous_center == pytest.approx([-0.4, 1.2, 0.5], abs=1e-6)
    assert laptop.center == pytest.approx([-1.02, 1.2, 0.52], abs=1e-6)
    # too far from where the shift puts it: not carried, the general merge decides
    state2 = MapState(_gaussians_at({7: (-0.4, 1.2, 0.5), 20: (-1.0, 1.25, 0.45),
                                     21: (-1.6, 0.4, 0.52)}),
                      _table({7: "laptop", 20: "sofa", 21: "laptop"}), frozen_rows=10)  # fmt: skip
    new[1] = Appearance(21, "laptop", np.array([-1.6, 0.4, 0.52]), f, 9, 0.9)
    events2 = finalize_events(gone, new, state2, UpdateConfig())
    assert state2.frozen_rows == 10 and 7 in state2.objects
    assert sorted((e.type, e.object_id) for e in events2) == [("moved", 4), ("moved", 15)]


def test_finalize_events_keeps_the_old_id_and_writes_jsonl(tmp_path):
    g = _gaussians_at({2: (0.0, 0.0, 0.0), 5: (2.0, 1.0, 0.5), 6: (1.0, 1.0, 1.0)})
    table = _table({2: "box", 5: "cup", 6: "plant"})
    f = np.array([1.0, 0.0], np.float32)
    gone = [
        Disappearance(1, "cup", np.array([0.5, 0.5, 0.5]), f, 10, 1.0),
        Disappearance(3, "lamp", np.array([4.0, 0.0, 1.0]), f, 12, 1.2),
    ]
    new = [
        Appearance(5, "cup", np.array([2.0, 1.0, 0.5]), f, 7, 0.7),
        Appearance(6, "plant", np.array([1.0, 1.0, 1.0]), f, 14, 1.4),
    ]
    state = MapState(g, table)
    events = finalize_events(gone, new, state, UpdateConfig())
    assert state.frozen_rows == 0
    kinds = [(e.type, e.object_id) for e in events]
    assert kinds == [("moved", 1), ("disappeared", 3), ("appeared", 6)]
    # the moved cup now carries id 1 in the table and in the Gaussians; id 5 is gone
    assert 1 in table and 5 not in table and table[1].label == "cup"
    assert int((g.object_ids == 1).sum()) == 10 and int((g.object_ids == 5).sum()) == 0
    moved = events[0]
    assert moved.previous_center == [0.5, 0.5, 0.5]
    assert moved.center == pytest.approx([2.0, 1.0, 0.5], abs=1e-6)
    assert moved.frame == 10  # the later of disappearance (10) and appearance (7)
    path = write_events(tmp_path / "changes.jsonl", events)
    lines = path.read_text().splitlines()
    assert len(lines) == 3
    first = json.loads(lines[0])
    assert list(first) == ["type", "object_id", "label", "center", "previous_center", "frame",
                           "timestamp"]  # fmt: skip
    assert "previous_center" not in json.loads(lines[1])
    assert read_events(path) == [json.loads(x) for x in lines]


# ---------------------------------------------------------------------------------------------
# the per-frame step on a map state


def _state_and_graph():
    from gsg_core.graph import scene_graph as sg
    from gsg_core.mapping.mapper import MapState

    g = ds.map_gaussians([ds.BOX1, ds.BOX2])
    table = _table({1: "table", 2: "cabinet"})
    table[1].category, table[2].category = "Asset", "Asset"
    # a small object 3 "on" box 1 in the graph only (no Gaussians: it is never judged)
    table.objects[3] = MapObject(
        3, np.array([1.0, 0.0], np.float32), 1, Counter({"cup": 1}), category="Ordinary"
    )
    cfg = sg.GraphConfig()
    nodes = [
        sg.ObjectNode(1, "table", "Asset", np.array(ds.BOX1.center), ds.BOX1.lo, ds.BOX1.hi, 100),
        sg.ObjectNode(2, "cabinet", "Asset", np.array(ds.BOX2.center), ds.BOX2.lo, ds.BOX2.hi, 100),
        sg.ObjectNode(
            3,
            "cup",
            "Ordinary",
            np.array([0.35, 2.0, 0.55]),
            np.array([0.3, 1.95, 0.5]),
            np.array([0.4, 2.05, 0.6]),
            10,
        ),
    ]
    graph = sg.build_graph(nodes, cfg)
    assert sg.parent(graph, 3) == 1
    state = MapState(g, table, keyframes=["old keyframe"])
    return state, graph, cfg


def test_detector_deletes_after_three_frames_and_reparents_children():
    from gsg_core.dynamic.changes import ChangeDetector
    from gsg_core.graph import scene_graph as sg

    state, graph, gcfg = _state_and_graph()
    r = ds.renderer()
    det = ChangeDetector(UpdateConfig(evidence_frames=3), r, gcfg)
    pose = ds.true_pose()
    rgb, depth, _ = ds.observe([ds.BOX2], pose)  # box 1 is gone
    n0 = len(state.gaussians)
    state.frozen_rows = n0
    rows1 = int((state.gaussians.object_ids == 1).sum())
    for k in range(2):
        fc = det.step(k, 0.1 * k, ds.CAMERA, pose, rgb, depth, state, graph)
        assert not fc.deleted and 1 in state.objects and state.keyframes
    fc = det.step(2, 0.2, ds.CAMERA, pose, rgb, depth, state, graph)
    assert [d.object_id for d in fc.deleted] == [1]
    assert fc.deleted[0].label == "table" and fc.deleted[0].frame == 2
    assert fc.rows_deleted_before == rows1 and state.frozen_rows == n0 - rows1
    assert 1 not in state.objects and int((state.gaussians.object_ids == 1).sum()) == 0
    assert len(state.gaussians) == n0 - rows1
    assert state.keyframes == []  # cleared
    # the asset's node went; its child (not itself confirmed gone) now hangs from the room
    assert 1 not in graph and 3 in graph and sg.parent(graph, 3) == sg.ROOM_ID
    assert 2 in state.objects


def test_detector_one_bad_frame_deletes_nothing():
    from gsg_core.dynamic.changes import ChangeDetector

    state, graph, gcfg = _state_and_graph()
    r = ds.renderer()
    det = ChangeDetector(UpdateConfig(evidence_frames=3), r, gcfg)
    pose = ds.true_pose()
    good = ds.observe([ds.BOX1, ds.BOX2], pose)
    bad = ds.observe([ds.BOX2], pose)  # one frame where box 1 looks absent
    for k, (rgb, depth, _) in enumerate([good, bad, good, bad, bad, good]):
        fc = det.step(k, 0.1 * k, ds.CAMERA, pose, rgb, depth, state, graph)
        assert not fc.deleted
    assert set(state.objects.ids()) == {1, 2, 3} and 1 in graph


def test_new_object_fragments_are_merged_into_one_appearance():
    from gsg_core.dynamic.fragments import merge_fragments
    from gsg_core.mapping.mapper import MapState

    g = _gaussians_at({5: (1.0, 1.0, 1.0), 6: (1.05, 1.0, 1.0), 7: (3.0, 0.0, 0.0),
                       8: (1.02, 1.0, 1.0)})  # fmt: skip
    g.object_ids[g.object_ids == 6] = 6  # same sizes: the lowest id (first in order) wins ties
    table = _table({5: "book", 6: "book", 7: "book", 8: "cup"})
    state = MapState(g, table)
    born = {5: (4, 0.4), 6: (2, 0.2), 7: (3, 0.3), 8: (5, 0.5)}
    out = merge_fragments(state, born, 0.15)
    assert sorted(out) == [5, 7, 8]  # 6 joined 5 (same label, 5 cm); 7 is far; 8 is a cup
    assert out[5] == (2, 0.2)  # the earliest frame of the group
    assert table[5].n_obs == 2 and 6 not in table
    assert int((g.object_ids == 5).sum()) == 20 and int((g.object_ids == 6).sum()) == 0


def test_new_pieces_of_one_large_object_are_merged_by_box_gap():
    from gsg_core.dynamic.fragments import box_gap, merge_fragments
    from gsg_core.mapping.mapper import MapState

    assert box_gap(np.zeros(3), np.ones(3), np.array([1.5, 0, 0]), np.array([2.0, 1, 1])) == 0.5
    assert box_gap(np.zeros(3), np.ones(3), np.full(3, 0.5), np.full(3, 2.0)) == 0.0
    # boxes of +-0.05 m: 5 and 6 are 2 cm apart, 7 is 2 cm beyond 6 (14 cm from 5), 8 is 16 cm
    # beyond 7; centres 12 cm apart, beyond the 5 cm centre distance used here
    centres = {5: (0.0, 0.0, 0.0), 6: (0.12, 0.0, 0.0), 7: (0.24, 0.0, 0.0), 8: (0.5, 0.0, 0.0)}
    born = {5: (1, 0.1), 6: (3, 0.3), 7: (0, 0.0), 8: (2, 0.2)}
    state = MapState(_gaussians_at(centres), _table(dict.fromkeys(centres, "sofa")))
    assert sorted(merge_fragments(state, dict(born), 0.05, 0.0)) == [5, 6, 7, 8]  # gap rule off
    state = MapState(_gaussians_at(centres), _table(dict.fromkeys(centres, "sofa")))
    out = merge_fragments(state, dict(born), 0.05, 0.03)
    assert sorted(out) == [5, 8]  # 7 joins through the box that 5 + 6 make together
    assert out[5] == (0, 0.0) and int((state.gaussians.object_ids == 5).sum()) == 30


def test_a_deleted_object_is_reported_where_the_loaded_map_had_it():
    from gsg_core.dynamic.changes import ChangeDetector

    # object 3: 10 loaded Gaussians at x = 0, then 10 added by the update at x = 0.6 (its new
    # place, associated with it before the evidence deleted it)
    g = _gaussians_at({3: (0.0, 0.0, 0.5), 4: (2.0, 0.0, 0.5)})
    g = g.cat(_gaussians_at({3: (0.6, 0.0, 0.5)}))
    state = MapState(g, _table({3: "sofa", 4: "lamp"}), keyframes=[1], frozen_rows=20)
    det = ChangeDetector(UpdateConfig(), renderer=None)
    gone = det._delete([3], 7, 0.7, state, None)
    assert state.frozen_rows == 10 and [d.object_id for d in gone] == [3]
    assert gone[0].center == pytest.approx([0.0, 0.0, 0.5], abs=1e-6)
    assert 3 not in state.objects and len(state.gaussians) == 10 and state.keyframes == []
    # without loaded rows of it (within one run), all its Gaussians count
    state = MapState(g, _table({3: "sofa", 4: "lamp"}))
    gone = ChangeDetector(UpdateConfig(), renderer=None)._delete([3], 7, 0.7, state, None)
    assert gone[0].center == pytest.approx([0.3, 0.0, 0.5], abs=1e-6)


# ---------------------------------------------------------------------------------------------
# a move shorter than the object's own size noise is no move


def test_move_threshold_is_a_floor_or_a_fraction_of_the_size():
    from gsg_core.dynamic.changes import is_a_move, move_threshold

    cfg = UpdateConfig(min_move_distance=0.05, min_move_fraction=0.1)
    assert move_threshold(np.array([0.4, 0.4, 0.45]), cfg) == pytest.approx(0.05)  # a stool
    assert move_threshold(np.array([2.0, 0.9, 0.8]), cfg) == pytest.approx(0.2)  # a sofa
    assert move_threshold(None, cfg) == pytest.approx(0.05)
    f = np.array([1.0, 0.0])
    stool = Disappearance(3, "stool", np.zeros(3), f, 5, 0.5, size=np.array([0.4, 0.4, 0.45]))
    for dx, moved in ((0.026, False), (0.049, False), (0.051, True), (0.3, True)):
        a = Appearance(9, "stool", np.array([dx, 0.0, 0.0]), f, 6, 0.6)
        assert is_a_move(stool, a, cfg) is moved, dx
    sofa = Disappearance(4, "sofa", np.zeros(3), f, 5, 0.5, size=np.array([2.0, 0.9, 0.8]))
    assert not is_a_move(sofa, Appearance(9, "sofa", np.array([0.15, 0, 0]), f, 6, 0.6), cfg)
    assert is_a_move(sofa, Appearance(9, "sofa", np.array([0.25, 0, 0]), f, 6, 0.6), cfg)


@pytest.mark.parametrize("frozen", [True, False])
def test_an_object_back_where_it_was_keeps_its_id_and_gaussians(frozen):
    """An update deleted stool 3 (its 10 loaded Gaussians) and mapped it again 2.6 cm away as
    object 9: no event; stool 3 gets its own Gaussians and table entry back, 9 is dropped. A cup
    that went 0.5 m is still 'moved'. ``frozen``: the stool's rows came from the loaded map (an
    update) or not (within one run)."""
    from gsg_core.dynamic.changes import ChangeDetector

    g = _gaussians_at({3: (0.0, 0.0, 0.5), 4: (2.0, 0.0, 0.5), 5: (1.0, 1.0, 0.5)})
    table = _table({3: "stool", 4: "lamp", 5: "cup"})
    table[3].category = "Standalone"
    state = MapState(g, table, frozen_rows=30 if frozen else 0)
    stool_rows = g.select(g.object_ids == 3)
    cfg = UpdateConfig(min_object_gaussians=5)
    gone = ChangeDetector(cfg, renderer=None)._delete([3, 5], 7, 0.7, state, None)
    assert [d.object_id for d in gone] == [3, 5] and gone[0].rows_frozen is frozen
    assert state.frozen_rows == (10 if frozen else 0)
    # the mapping after the deletion made objects 9 (the stool again) and 10 (the cup elsewhere)
    state.gaussians = state.gaussians.cat(_gaussians_at({9: (0.026, 0.0, 0.5),
                                                         10: (1.0, 1.5, 0.5)}))  # fmt: skip
    for oid, label in ((9, "stool"), (10, "cup")):
        state.objects.objects[oid] = MapObject(oid, np.array([1.0, 0.0], np.float32), 3,
                                               Counter({label: 3}))  # fmt: skip
    new = [Appearance(9, "stool", np.array([0.026, 0.0, 0.5]), np.array([1.0, 0.0]), 9, 0.9,
                      np.full(3, 0.1)),
           Appearance(10, "cup", np.array([1.0, 1.5, 0.5]), np.array([1.0, 0.0]), 9, 0.9,
                      np.full(3, 0.1))]  # fmt: skip
    events = finalize_events(gone, new, state, cfg)
    assert [(e.type, e.object_id) for e in events] == [("moved", 5)]
    assert sorted(state.objects.ids()) == [3, 4, 5]
    assert state.objects[3] is gone[0].entry and state.objects[3].category == "Standalone"
    ids = state.gaussians.object_ids
    assert int((ids == 9).sum()) == 0 and int((ids == 3).sum()) == 10
    back = state.gaussians.select(ids == 3)
    for name in ("means", "log_radii", "opacity_logits", "colors", "features"):
        assert torch.equal(getattr(back, name), getattr(stool_rows, name))
    if frozen:  # back among the frozen rows, after the lamp's
        assert state.frozen_rows == 20 and torch.equal(ids[:20], torch.tensor([4] * 10 + [3] * 10))
    else:
        assert state.frozen_rows == 0


# ---------------------------------------------------------------------------------------------
# within one run


def _ev(oid: int, verdict: str) -> ObjectEvidence:
    return ObjectEvidence(oid, verdict)


def test_within_one_run_the_geometry_added_during_the_evidence_becomes_a_new_object():
    """Object 3 had 10 Gaussians at x = 0 when its evidence began ('changed'); then 10 were
    added to it at x = 0.6 (its new place, still associated with it) with 3 more observations.
    Deleting it measures it where it was and keeps the 10 new ones as object 5."""
    from gsg_core.dynamic.changes import ChangeDetector

    state = MapState(_gaussians_at({3: (0.0, 0.0, 0.5), 4: (2.0, 0.0, 0.5)}),
                     _table({3: "sofa", 4: "lamp"}), keyframes=[])  # fmt: skip
    state.objects[3].n_obs = 4
    det = ChangeDetector(UpdateConfig(min_object_gaussians=5), renderer=None)
    det._note_reference(_ev(3, "changed"), 10, 4, 5)
    state.gaussians = state.gaussians.cat(_gaussians_at({3: (0.6, 0.0, 0.5)}))
    state.objects[3].n_obs = 7
    (d,) = det._delete([3], 6, 0.6, state, None)
    assert d.center == pytest.approx([0.0, 0.0, 0.5], abs=1e-6) and d.kept_as == 5
    assert len(d.rows) == 10
    assert sorted(state.objects.ids()) == [4, 5] and state.objects[5].n_obs == 3
    ids = state.gaussians.object_ids
    assert torch.allclose(state.gaussians.means[ids == 5].mean(0), torch.tensor([0.6, 0.0, 0.5]))
    # an object still mapped where it stands is not gone: its evidence starts again
    state = MapState(_gaussians_at({3: (0.0, 0.0, 0.5)}), _table({3: "box"}))
    det = ChangeDetector(UpdateConfig(min_object_gaussians=5), renderer=None)
    det._note_reference(_ev(3, "changed"), 10, 1, 5)
    more = _gaussians_at({3: (0.0, 0.0, 0.5)})
    more.means[:, 2] += 0.01
    state.gaussians = state.gaussians.cat(more)
    det.log.streak[3] = 2
    assert det._mapped_where_it_was(3, state, 6)
    # the evidence starts again from this frame's vote, on all 20 Gaussians
    assert det.log.streak[3] == 1 and det._reference[3] == (20, 1) and det._streak_start[3] == 6
    state.gaussians = state.gaussians.cat(_gaussians_at({3: (0.6, 0.0, 0.5)}))
    assert not det._mapped_where_it_was(3, state, 7)  # its new Gaussians lie elsewhere


def test_views_from_before_a_change_that_see_its_place_are_dropped():
    from gsg_core.dynamic.changes import drop_views_before, sees_points
    from gsg_core.geometry import look_at_np
    from gsg_core.mapping.keyframes import Keyframe

    cam = ds.CAMERA
    at_box = look_at_np(np.array([0.0, -1.0, 1.0]), np.array([0.0, 1.0, 0.5]))
    away = look_at_np(np.array([0.0, -1.0, 1.0]), np.array([0.0, -3.0, 0.5]))
    pts = np.array([[0.0, 1.0, 0.5], [0.1, 1.0, 0.6]])
    assert sees_points(at_box, cam, pts) and not sees_points(away, cam, pts)

    def kf(i, pose):
        z = np.zeros((cam.height, cam.width))
        return Keyframe(i, z.astype(np.uint8)[..., None].repeat(3, -1), z.astype(np.float32),
                        pose, z.astype(np.int32), cam)  # fmt: skip

    views = [kf(0, at_box), kf(1, away), kf(7, at_box), kf(9, away)]
    state = MapState(keyframes=views[::2], final_views=list(views))
    drop_views_before(state, pts, 5)
    assert [v.index for v in state.final_views] == [1, 7, 9]
    assert [v.index for v in state.keyframes] == [7]


def test_within_one_run_born_objects_are_not_judged_and_a_deleted_ones_place_was_seen():
    """Born within one run: started over mapped surface where an earlier view saw through its
    place (2), or where a deleted object stood (7). Not born: started over mapped surface where
    the earlier view saw it (6: detected late), or on space never seen (8)."""
    from gsg_core.dynamic.session import ChangeSession
    from gsg_core.geometry import look_at_np
    from gsg_core.mapping.keyframes import Keyframe
    from gsg_core.mapping.mapper import FrameReport
    from gsg_core.types import Camera, Frame

    cam = ds.CAMERA
    pose = look_at_np(np.array([0.0, -1.0, 0.5]), np.array([0.0, 1.0, 0.5]))
    # the earlier view observed a surface 3 m away: through object 2 (1 m), at object 6 (3 m)
    view = Keyframe(1, np.zeros((cam.height, cam.width, 3), np.uint8),
                    np.full((cam.height, cam.width), 3.0, np.float32), pose,
                    np.zeros((cam.height, cam.width), np.int32), cam)  # fmt: skip
    g = _gaussians_at({2: (0.0, 0.0, 0.5), 6: (0.0, 2.0, 0.5), 7: (1.0, 0.02, 0.5),
                       8: (3.0, 0.0, 0.5)})  # fmt: skip
    state = MapState(g, _table({2: "box", 6: "vase", 7: "box", 8: "cup"}), keyframes=[view])
    session = ChangeSession(UpdateConfig(), None, None, born="over_map")
    session.gone.append(Disappearance(1, "box", np.array([1.0, 0.0, 0.5]), np.ones(2), 3, 0.3,
                                      np.array([0.2, 0.2, 0.2])))  # fmt: skip
    frame = Frame(4, 0.4, np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32),
                  Camera(4.0, 4.0, 2.0, 2.0, 4, 4))  # fmt: skip
    report = FrameReport(4, new_over_map={2: 0.9, 6: 0.9, 7: 0.0, 8: 0.1})
    session.after_frame(state, frame, report)
    assert session.born == {2: (4, 0.4), 7: (4, 0.4)}
    assert not session.judged(2) and not session.judged(7) and session.judged(6)
    assert state.keyframes == []  # it showed object 2's place empty
    assert ChangeSession(UpdateConfig(judge_new_objects=True), None, None,
                         born="over_map").judged(2)  # fmt: skip
