"""The synthetic renderer against analytic truth: plane depth, ids and depth of known primitives,
pose conventions by reprojecting a known 3D point into two frames."""

from __future__ import annotations

import numpy as np
import pytest

from gsg_core.geometry import look_at_np
from gsg_plugins.sources.synthetic.layout import Scene
from gsg_plugins.sources.synthetic.raycast import (
    BOX,
    CYLINDER,
    SPHERE,
    Lighting,
    Primitive,
    Room,
    cast,
    intersect,
    quantize,
    render_frame,
    shade,
    shade_linear,
)
from gsg_plugins.sources.synthetic.textures import Texture, value_noise, value_noise_numpy

W, H = 64, 48
K = np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]])


def _tex(seed=1):
    return Texture("plain", np.array([[0.6, 0.5, 0.4]]), 0.1, seed)


def _room(size=(4.0, 3.0, 2.5)):
    return Room(np.array(size), [_tex(i) for i in range(6)])


def _prim(shape, c, half, oid, R=None):
    return Primitive(
        shape,
        np.eye(3) if R is None else R,
        np.array(c, float),
        np.array(half, float),
        oid,
        _tex(oid),
    )


def _pixel_dirs(T):
    u = (np.arange(W) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(H) + 0.5 - K[1, 2]) / K[1, 1]
    d = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((H, W))), -1)
    return d @ T[:3, :3].T


def test_floor_depth_straight_down_is_camera_height():
    T = look_at_np([0.3, -0.2, 1.5], [0.3, -0.2, 0.0])
    rc = cast([], _room(), T, K, W, H)
    np.testing.assert_allclose(rc.depth, 1.5, atol=1e-9)
    assert np.all(rc.prim == -1 - 4)  # room face 4 = floor


@pytest.mark.parametrize("target", [[1.9, 0.7, 0.4], [-0.5, 1.5, 2.0], [-2.0, -1.0, 1.0]])
def test_tilted_view_depth_matches_ray_plane_formula(target):
    room = _room()
    eye = np.array([0.2, -0.4, 1.3])
    T = look_at_np(eye, target)
    rc = cast([], room, T, K, W, H)
    d = _pixel_dirs(T)  # camera-z component 1, so t is the z-depth
    best = np.full((H, W), np.inf)
    for ax in range(3):
        for bound in (room.lo[ax], room.hi[ax]):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (bound - eye[ax]) / d[..., ax]
            p = eye + t[..., None] * d
            inside = np.all((p >= room.lo - 1e-9) & (p <= room.hi + 1e-9), -1) & (t > 0)
            best = np.where(inside & (t < best), t, best)
    np.testing.assert_allclose(rc.depth, best, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    "shape,half,front",
    [
        (BOX, [0.2, 0.25, 0.3], 0.25),
        (CYLINDER, [0.2, 0.2, 0.3], 0.2),
        (SPHERE, [0.2, 0.2, 0.2], 0.2),
    ],
)
def test_known_primitive_id_and_depth_at_centre_pixel(shape, half, front):
    # camera 1.5 m in front of the primitive's centre, looking at it along +y
    p = _prim(shape, [0.1, 0.4, 1.0], half, 7)
    T = look_at_np([0.1, 0.4 - 1.5, 1.0], [0.1, 0.4, 1.0])
    rc = cast([p], _room(), T, K, W, H)
    sh = shade(rc, [p], _room(), Lighting())
    # the principal point (32, 24) is the corner of four pixels: all see the front surface
    for v in (H // 2 - 1, H // 2):
        for u in (W // 2 - 1, W // 2):
            assert sh.ids[v, u] == 7
    assert sh.ids[0, 0] == 0
    if shape == BOX:
        np.testing.assert_allclose(sh.depth[H // 2, W // 2], 1.5 - front, atol=1e-6)
    else:  # curved front: the pixel centre ray is 0.5 px off axis, depth within a hair of 1.5 - r
        assert abs(sh.depth[H // 2, W // 2] - (1.5 - front)) < 2e-3
    assert sh.rgb.dtype == np.uint8 and sh.rgb.shape == (H, W, 3)


def test_intersections_against_brute_force_marching():
    rng = np.random.default_rng(0)
    for shape in (BOX, CYLINDER, SPHERE):
        o = np.array([0.3, -2.5, 0.4])
        d = rng.normal(size=(200, 3)) * 0.4 + np.array([0.0, 1.0, 0.0])
        t = intersect(shape, o, d)
        ts = np.linspace(0, 6, 60001)
        for k in range(len(d)):
            p = o + ts[:, None] * d[k]
            if shape == BOX:
                inside = np.all(np.abs(p) <= 1, 1)
            elif shape == CYLINDER:
                inside = (p[:, 0] ** 2 + p[:, 1] ** 2 <= 1) & (np.abs(p[:, 2]) <= 1)
            else:
                inside = (p * p).sum(1) <= 1
            if inside.any():
                assert abs(t[k] - ts[np.argmax(inside)]) < 2e-4
            else:
                assert np.isinf(t[k]) or t[k] > 0  # grazing misses of the march are fine
                assert np.isinf(t[k]) or np.abs(o + t[k] * d[k]).max() <= 1 + 1e-6


def test_rotated_scaled_box_depth_matches_plane_of_its_face():
    yaw = 0.5
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    p = _prim(BOX, [0.0, 0.0, 1.0], [0.3, 0.1, 0.2], 3, R)
    eye = np.array([0.0, -1.2, 1.05])
    T = look_at_np(eye, [0.0, 0.0, 1.0])
    rc = cast([p], _room(), T, K, W, H)
    d = _pixel_dirs(T)
    n = R[:, 1] * -1  # the face whose outward normal is the box's local -y
    c = n @ (p.c + n * 0.1)
    t = (c - n @ eye) / (d @ n)
    hit = rc.prim == 0
    pts = eye + t[..., None] * d
    on_face = np.all(np.abs((pts - p.c) @ R) <= p.half + 1e-9, -1)
    assert hit.sum() > 50
    np.testing.assert_allclose(rc.depth[hit & on_face], t[hit & on_face], atol=1e-9)


def test_pose_convention_reprojection_in_two_frames():
    """A small sphere at a known world point: projecting it with K and inv(T_wc) in two different
    frames lands on its id, at its depth, and back-projecting that pixel returns the point."""
    X = np.array([0.7, 0.5, 0.9])
    r = 0.06  # 1.5-2 px in these views, so the pixel holding the projected centre sees it
    sphere = _prim(SPHERE, X, [r, r, r], 9)
    room = _room()
    scene = Scene(room, [sphere], Lighting())
    poses = [
        look_at_np([-1.0, -1.0, 1.5], [0.9, 0.6, 0.7]),
        look_at_np([1.6, -0.8, 1.2], [0.4, 0.7, 1.0]),
    ]
    for T in poses:
        rc = cast(scene.primitives(), room, T, K, W, H)
        sh = shade(rc, scene.primitives(), room, Lighting())
        Xc = np.linalg.inv(T) @ np.append(X, 1.0)
        u, v = K[0, 0] * Xc[0] / Xc[2] + K[0, 2], K[1, 1] * Xc[1] / Xc[2] + K[1, 2]
        iu, iv = int(np.floor(u)), int(np.floor(v))
        assert 0 <= iu < W and 0 <= iv < H
        assert sh.ids[iv, iu] == 9
        assert abs(sh.depth[iv, iu] - Xc[2]) < r
        z = sh.depth[iv, iu]
        pc = np.array(
            [(iu + 0.5 - K[0, 2]) / K[0, 0] * z, (iv + 0.5 - K[1, 2]) / K[1, 1] * z, z, 1.0]
        )
        assert np.linalg.norm((T @ pc)[:3] - X) < r + 1e-6


def _busy_scene():
    """A box, a sphere and a cylinder in front of the walls: edges and texture everywhere."""
    prims = [
        _prim(BOX, [0.5, 0.3, 0.4], [0.3, 0.2, 0.4], 3),
        _prim(SPHERE, [-0.3, 0.6, 0.5], [0.25, 0.25, 0.25], 4),
        _prim(CYLINDER, [0.2, -0.5, 0.3], [0.15, 0.15, 0.3], 5),
    ]
    for i, p in enumerate(prims):  # fine, high-contrast texture: aliasing shows
        p.texture = Texture("plain", np.array([[0.8, 0.3, 0.5]]), 0.03, 11 + i)
    return prims, _room(), look_at_np([-1.2, -1.1, 1.3], [0.3, 0.2, 0.4])


def test_antialias_one_sample_is_the_plain_cast():
    prims, room, T = _busy_scene()
    ref = shade(cast(prims, room, T, K, W, H), prims, room, Lighting())
    got = render_frame(prims, room, Lighting(), T, K, W, H, samples=1)
    np.testing.assert_array_equal(got.rgb, ref.rgb)
    np.testing.assert_array_equal(got.depth, ref.depth)
    np.testing.assert_array_equal(got.ids, ref.ids)


@pytest.mark.parametrize("samples", [2, 3])
def test_antialias_colour_is_the_mean_of_sub_pixel_rays_geometry_the_centre_ray(samples):
    """Reference: one cast per sub-pixel offset (rays shifted by hand), shaded and averaged;
    depth, ids and incidence must be those of the single ray through each pixel's centre."""
    prims, room, T = _busy_scene()
    centre = cast(prims, room, T, K, W, H)
    c_rgb, c_ids, c_cos = shade_linear(centre, prims, room, Lighting())
    acc = np.zeros((H, W, 3))
    base = np.stack(
        np.broadcast_arrays(
            ((np.arange(W) + 0.5 - K[0, 2]) / K[0, 0])[None, :],
            ((np.arange(H) + 0.5 - K[1, 2]) / K[1, 1])[:, None],
            np.ones((H, W)),
        ),
        -1,
    )
    for a in range(samples):
        for b in range(samples):
            rays = base.copy()
            rays[..., 0] += ((a + 0.5) / samples - 0.5) / K[0, 0]
            rays[..., 1] += ((b + 0.5) / samples - 0.5) / K[1, 1]
            acc += shade_linear(cast(prims, room, T, K, W, H, rays), prims, room, Lighting())[0]
    got = render_frame(prims, room, Lighting(), T, K, W, H, samples=samples)
    want = quantize(acc / samples**2)
    assert np.abs(got.rgb.astype(int) - want.astype(int)).max() <= 1  # float summation order
    np.testing.assert_allclose(got.depth, centre.depth, rtol=1e-6)
    np.testing.assert_array_equal(got.ids, c_ids)
    np.testing.assert_allclose(got.cos_incidence, c_cos, atol=1e-6)
    # the filter does something: edges and fine texture differ from the centre sample
    diff = np.abs(got.rgb.astype(int) - quantize(c_rgb).astype(int)).max(-1)
    assert (diff > 8).mean() > 0.02


def test_antialias_rejects_zero_samples():
    prims, room, T = _busy_scene()
    with pytest.raises(ValueError, match="samples"):
        render_frame(prims, room, Lighting(), T, K, W, H, samples=0)


def test_value_noise_kernel_matches_numpy_reference():
    p = np.random.default_rng(3).normal(size=(5000, 3)) * 40.0
    for seed in (0, 7, 123456):
        np.testing.assert_array_equal(value_noise(p, seed), value_noise_numpy(p, seed))
    v = value_noise(p, 7)
    assert v.min() >= 0.0 and v.max() < 1.0 and v.std() > 0.05
