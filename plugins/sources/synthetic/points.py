"""The labelled surface point cloud of a synthetic scene (ground truth of 3D semantic segmentation).

Points are drawn uniformly on every surface (the room's six faces and every primitive) at about one
per ``spacing``^2, and only those seen by the trajectory are kept: a point is kept when, in at least
one of the checked frames, it projects inside the image and its depth agrees with the rendered depth
there. Surfaces nobody can see (the backs of cabinets against a wall, the underside of a cup) are
thus not part of the ground truth, as in a scanned mesh.
"""

from __future__ import annotations

import numpy as np

from gsg_plugins.sources.synthetic.layout import Scene
from gsg_plugins.sources.synthetic.objects import CLASS_NAMES
from gsg_plugins.sources.synthetic.raycast import BOX, CYLINDER, Primitive, cast, pixel_rays


def _box_points(p: Primitive, spacing: float, rng: np.random.Generator) -> np.ndarray:
    out = []
    h = p.half
    for ax in range(3):
        a, b = (ax + 1) % 3, (ax + 2) % 3
        area = 4 * h[a] * h[b]
        n = int(np.ceil(area / spacing**2))
        for sgn in (-1.0, 1.0):
            q = np.empty((n, 3))
            q[:, ax] = sgn
            q[:, a] = rng.uniform(-1, 1, n)
            q[:, b] = rng.uniform(-1, 1, n)
            out.append(q)
    return np.concatenate(out)


def _cylinder_points(p: Primitive, spacing: float, rng: np.random.Generator) -> np.ndarray:
    r, hh = float(np.mean(p.half[:2])), p.half[2]
    n_side = int(np.ceil(2 * np.pi * r * 2 * hh / spacing**2))
    n_cap = int(np.ceil(np.pi * r * r / spacing**2))
    ang = rng.uniform(0, 2 * np.pi, n_side)
    side = np.stack([np.cos(ang), np.sin(ang), rng.uniform(-1, 1, n_side)], 1)
    caps = []
    for sgn in (-1.0, 1.0):
        rr = np.sqrt(rng.uniform(0, 1, n_cap))
        a = rng.uniform(0, 2 * np.pi, n_cap)
        caps.append(np.stack([rr * np.cos(a), rr * np.sin(a), np.full(n_cap, sgn)], 1))
    return np.concatenate([side, *caps])


def _sphere_points(p: Primitive, spacing: float, rng: np.random.Generator) -> np.ndarray:
    a, b, c = p.half
    pw = 1.6
    area = 4 * np.pi * (((a * b) ** pw + (a * c) ** pw + (b * c) ** pw) / 3) ** (1 / pw)
    n = int(np.ceil(area / spacing**2))
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def primitive_points(p: Primitive, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """[n,3] world points on the surface of ``p``."""
    if p.shape == BOX:
        q = _box_points(p, spacing, rng)
    elif p.shape == CYLINDER:
        q = _cylinder_points(p, spacing, rng)
    else:
        q = _sphere_points(p, spacing, rng)
    return (q * p.half) @ p.R.T + p.c


def room_points(scene: Scene, spacing: float, rng: np.random.Generator) -> np.ndarray:
    lo, hi = scene.room.lo, scene.room.hi
    out = []
    for ax in range(3):
        a, b = (ax + 1) % 3, (ax + 2) % 3
        area = (hi[a] - lo[a]) * (hi[b] - lo[b])
        n = int(np.ceil(area / spacing**2))
        for val in (lo[ax], hi[ax]):
            q = np.empty((n, 3))
            q[:, ax] = val
            q[:, a] = rng.uniform(lo[a], hi[a], n)
            q[:, b] = rng.uniform(lo[b], hi[b], n)
            out.append(q)
    return np.concatenate(out)


def visible_mask(
    points: np.ndarray,
    scene: Scene,
    poses: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    rel_tol: float = 0.01,
    abs_tol: float = 0.01,
) -> np.ndarray:
    """[M] bool: seen (unoccluded, in the image) from at least one of ``poses``."""
    prims = scene.primitives()
    room = scene.room
    rays = pixel_rays(K, width, height)
    seen = np.zeros(len(points), dtype=bool)
    for T in poses:
        depth = cast(prims, room, T, K, width, height, rays).depth
        Rcw = T[:3, :3].T
        pc = (points - T[:3, 3]) @ Rcw.T
        z = pc[:, 2]
        ok = z > 0.05
        u = np.floor(K[0, 0] * pc[:, 0] / np.where(ok, z, 1.0) + K[0, 2]).astype(np.int64)
        v = np.floor(K[1, 1] * pc[:, 1] / np.where(ok, z, 1.0) + K[1, 2]).astype(np.int64)
        ok &= (u >= 0) & (u < width) & (v >= 0) & (v < height)
        idx = np.nonzero(ok & ~seen)[0]
        d = depth[v[idx], u[idx]]
        good = np.abs(d - z[idx]) < abs_tol + rel_tol * z[idx]
        seen[idx[good]] = True
    return seen


def semantic_points(
    scene: Scene,
    poses: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    spacing: float,
    seed: int,
):
    """Points [M,3], object ids [M], class indices [M] (into CLASS_NAMES) of the visible surfaces."""
    rng = np.random.default_rng([seed, 505])
    pts = [room_points(scene, spacing, rng)]
    ids = [np.zeros(len(pts[0]), dtype=np.int32)]
    for p in scene.primitives():
        q = primitive_points(p, spacing, rng)
        pts.append(q)
        ids.append(np.full(len(q), p.obj_id, dtype=np.int32))
    points = np.concatenate(pts)
    object_ids = np.concatenate(ids)
    keep = visible_mask(points, scene, poses, K, width, height)
    points, object_ids = points[keep], object_ids[keep]
    lut = np.zeros(max(scene.objects, default=0) + 1, dtype=np.int32)
    for o in scene.objects.values():
        lut[o.id] = CLASS_NAMES.index(o.label)
    labels = lut[object_ids]
    return points.astype(np.float32), object_ids, labels
