"""Densification: the new-pixel mask against hand-built renders, and Gaussian seeding."""

from __future__ import annotations

import math

import numpy as np
import torch

from gsg_core.codebook import PALETTE, instance_feature
from gsg_core.mapping.densify import (
    coarse_detail_mask,
    frame_offset,
    median_depth_error,
    new_pixel_mask,
    seed_gaussians,
    subsample_grid,
)
from gsg_core.types import Camera


def test_new_pixel_mask_by_hand() -> None:
    sil = torch.tensor([[0.2, 0.9, 0.9, 0.9], [0.9, 0.9, 0.9, 0.49]])
    d_obs = torch.tensor([[2.0, 2.0, 1.0, 2.0], [0.0, 3.0, 2.0, 2.0]])
    d_rend = torch.tensor([[0.5, 2.01, 2.0, 1.9], [1.0, 3.02, 2.01, 1.0]])
    # valid & S >= 0.5: (0,1) 0.01, (0,2) 1.0, (0,3) 0.1, (1,1) 0.02, (1,2) 0.01 -> median 0.02
    assert math.isclose(median_depth_error(sil, d_rend, d_obs, 0.5), 0.02, rel_tol=1e-5)
    m = new_pixel_mask(sil, d_rend, d_obs, 0.5, 20.0)
    expect = torch.tensor([
        [True, False, True, False],   # S < 0.5; ok; in front by 1.0 > 20*0.02; behind (D_obs > D_rend)
        [False, False, False, True],  # invalid depth never; ok; ok; S < 0.5
    ])  # fmt: skip
    assert torch.equal(m, expect)
    # with factor 60 the 1.0 m error (< 60 * 0.02) is not new geometry
    assert not new_pixel_mask(sil, d_rend, d_obs, 0.5, 60.0)[0, 2]


def test_empty_map_everything_valid_is_new() -> None:
    z = torch.zeros(3, 4)
    d = torch.ones(3, 4)
    d[1, 1] = 0
    m = new_pixel_mask(z, z, d)
    assert int(m.sum()) == 11 and not m[1, 1]


def test_subsample_grid() -> None:
    g = subsample_grid((5, 6), 2, (1, 0))
    assert g.sum() == 2 * 3 and g[1, 0] and g[3, 4] and not g[0, 0]
    assert subsample_grid((3, 3), 1).all()
    assert frame_offset(7, 3, 0) == frame_offset(7, 3, 0)
    assert all(0 <= o < 3 for o in frame_offset(7, 3, 0))


def test_seed_gaussians_back_projects_pixels() -> None:
    cam = Camera(100.0, 80.0, 2.0, 1.5, 4, 3)
    pose = torch.eye(4)
    pose[:3, 3] = torch.tensor([1.0, 2.0, 3.0])
    rgb = torch.rand(3, 4, 3)
    depth = torch.full((3, 4), 2.0)
    depth[0, 0] = 0.0
    mask = torch.zeros(3, 4, dtype=torch.bool)
    mask[0, 0] = mask[2, 3] = mask[1, 1] = True
    ids = torch.zeros(3, 4, dtype=torch.long)
    ids[2, 3] = 5
    g = seed_gaussians(rgb, depth, mask, ids, cam, pose, opacity=0.5, radius_scale=1.0, subsample=2)
    assert len(g) == 2  # (0,0) has no depth
    # pixel (v=1, u=1): centre (1.5, 1.5) -> x = (1.5-2)/100*2, y = 0; then + t
    torch.testing.assert_close(g.means[0], torch.tensor([1.0 - 0.01, 2.0, 5.0]))
    # pixel (v=2, u=3): centre (3.5, 2.5)
    torch.testing.assert_close(
        g.means[1], torch.tensor([1.0 + 1.5 / 100 * 2, 2.0 + 1.0 / 80 * 2, 5.0])
    )
    torch.testing.assert_close(g.colors, torch.stack([rgb[1, 1], rgb[2, 3]]))
    torch.testing.assert_close(g.opacities, torch.full((2,), 0.5))
    torch.testing.assert_close(g.radii, torch.full((2,), 2 * 2.0 / 90.0))  # subsample x z / mean f
    assert g.object_ids.tolist() == [0, 5]
    torch.testing.assert_close(g.features[1], torch.from_numpy(PALETTE[5]))
    torch.testing.assert_close(g.features[0], torch.zeros(3))


def test_codebook_ids() -> None:
    f = instance_feature(np.array([0, 1, 199, 200, -1]))
    np.testing.assert_array_equal(f[0], 0)
    np.testing.assert_array_equal(f[3], f[1])  # id 200 wraps onto id 1
    np.testing.assert_array_equal(f[4], 0)
    assert PALETTE.shape == (200, 3)
    assert len(np.unique(PALETTE, axis=0)) == 200
    np.testing.assert_allclose(PALETTE[1] * 255, [174, 199, 232], atol=1e-4)  # ScanNet "wall"


def test_colour_error_adds_pixels_where_the_map_is_wrong() -> None:
    sil = torch.ones(2, 3)
    d = torch.full((2, 3), 2.0)
    d[1, 2] = 0.0  # invalid depth: never new
    obs = torch.zeros(2, 3, 3)
    rend = torch.zeros(2, 3, 3)
    rend[0, 0] = torch.tensor([0.3, 0.0, 0.0])  # mean abs error 0.1: not above 0.1
    rend[0, 1] = torch.tensor([0.3, 0.3, 0.0])  # 0.2
    rend[1, 2] = torch.tensor([1.0, 1.0, 1.0])  # 1.0 but invalid depth
    m = new_pixel_mask(sil, d, d, 0.5, 50.0, rend, obs, 0.1)
    assert torch.equal(m, torch.tensor([[False, True, False], [False, False, False]]))
    assert not new_pixel_mask(sil, d, d, 0.5, 50.0, rend, obs, 0.0).any()  # off by default


def test_coarse_detail_mask_by_hand() -> None:
    # this view's seeding radius: footprint_scale x depth = 0.01 x 2 m = 2 cm
    d = torch.full((2, 3), 2.0)
    d[1, 2] = 0.0
    r = torch.tensor([[0.03, 0.05, 0.05], [0.05, 0.01, 0.05]])
    obs = torch.zeros(2, 3, 3)
    rend = torch.full((2, 3, 3), 0.1)  # mean abs error 0.1 everywhere
    rend[1, 0] = 0.02  # coarse but the colour is right
    m = coarse_detail_mask(r, d, 0.01, 2.0, rend, obs, 0.05)
    # (0,0) 3 cm is not > 2 x 2 cm; (0,1), (0,2) 5 cm are; (1,0) colour fine; (1,1) fine radius;
    # (1,2) invalid depth
    assert torch.equal(m, torch.tensor([[False, True, True], [False, False, False]]))
    assert coarse_detail_mask(r, d, 0.01, 1.0, rend, obs, 0.05)[0, 0]  # 3 cm > 1 x 2 cm
