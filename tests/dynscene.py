"""A small hand-built scene for the tracking and change-detection tests (not a test file).

World z up, metres. A textured back wall (y = 3), a textured floor (z = 0) and axis-aligned boxes
(objects with ids 1, 2, ...). Observations are **ray cast analytically** (exact depth, colour = a
smooth procedural texture at the hit point), and the map is a set of Gaussians sampled on the same
surfaces with the texture's colour, so the map approximates the world the way a real map does and
the true pose is not a special point of the renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gsg_core.gaussians import Gaussians
from gsg_core.geometry import look_at_np, se3_exp
from gsg_core.types import Camera

CAMERA = Camera(fx=72.0, fy=72.0, cx=48.0, cy=36.0, width=96, height=72)

WALL_Y = 3.0
ROOM_X = (-2.2, 2.2)
ROOM_Z = (0.0, 2.6)
FLOOR_Y = (0.3, WALL_Y)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box object."""

    object_id: int
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    seed: int

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.center) - np.asarray(self.size) / 2

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.center) + np.asarray(self.size) / 2


BOX1 = Box(1, (0.35, 2.0, 0.25), (0.5, 0.4, 0.5), 21)
BOX2 = Box(2, (-0.55, 2.2, 0.35), (0.4, 0.4, 0.7), 22)


def texture(p: np.ndarray, seed: int) -> np.ndarray:
    """[M,3] colours in [0,1] at points [M,3]: sinusoids of several frequencies + a soft checker."""
    rng = np.random.default_rng(seed)
    c = np.full((len(p), 3), 0.5)
    for freq, amp in ((3.0, 0.18), (6.0, 0.14), (10.0, 0.08)):
        k = rng.normal(size=(3, 3))
        k = k / np.linalg.norm(k, axis=0, keepdims=True) * freq
        c += amp * np.sin(p @ k + rng.uniform(0, 2 * np.pi, size=3))
    checker = np.sin(p[:, 0] * 8.0) * np.sin(p[:, 1] * 8.0) * np.sin(p[:, 2] * 8.0 + 0.7)
    c += 0.12 * np.tanh(2 * checker)[:, None] * rng.choice([-1.0, 1.0], size=3)
    return np.clip(c, 0.02, 0.98)


def rays(camera: Camera, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(origin [3], unit directions [H*W,3]) in the world through the pixel centres."""
    v, u = np.meshgrid(np.arange(camera.height) + 0.5, np.arange(camera.width) + 0.5, indexing="ij")
    d_cam = np.stack(
        [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1
    )
    d = d_cam.reshape(-1, 3) @ pose[:3, :3].T
    return pose[:3, 3].copy(), d


def raycast(boxes: list[Box], pose: np.ndarray, camera: Camera = CAMERA):
    """Exact (rgb [H,W,3] float32 in [0,1], depth [H,W] float32 camera z, ids [H,W] int32)."""
    o, d = rays(camera, pose)
    n = len(d)
    t_best = np.full(n, np.inf)
    ident = np.zeros(n, dtype=np.int64)  # 0 wall/floor (texture chosen by the hit), k box id
    surf = np.zeros(n, dtype=np.int64)  # 0 none, 1 wall, 2 floor, 3 box
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (WALL_Y - o[1]) / d[:, 1]
        hit = o + t[:, None] * d
        ok = (
            (t > 0) & (hit[:, 0] >= ROOM_X[0]) & (hit[:, 0] <= ROOM_X[1]) & (hit[:, 2] <= ROOM_Z[1])
        )
        ok &= hit[:, 2] >= ROOM_Z[0]
        better = ok & (t < t_best)
        t_best[better], surf[better] = t[better], 1
        t = (0.0 - o[2]) / d[:, 2]
        hit = o + t[:, None] * d
        ok = (t > 0) & (hit[:, 0] >= ROOM_X[0]) & (hit[:, 0] <= ROOM_X[1])
        ok &= (hit[:, 1] >= FLOOR_Y[0]) & (hit[:, 1] <= FLOOR_Y[1])
        better = ok & (t < t_best)
        t_best[better], surf[better] = t[better], 2
        for b in boxes:
            t0 = (b.lo - o) / d
            t1 = (b.hi - o) / d
            tn = np.nanmax(np.minimum(t0, t1), axis=1)
            tf = np.nanmin(np.maximum(t0, t1), axis=1)
            ok = (tn <= tf) & (tn > 0)
            better = ok & (tn < t_best)
            t_best[better], surf[better], ident[better] = tn[better], 3, b.object_id
    rgb = np.zeros((n, 3))
    hit = o + np.where(np.isfinite(t_best), t_best, 0)[:, None] * d
    for s, seed in ((1, 11), (2, 12)):
        m = surf == s
        rgb[m] = texture(hit[m], seed)
    for b in boxes:
        m = (surf == 3) & (ident == b.object_id)
        rgb[m] = texture(hit[m], b.seed)
    z_cam = (hit - o) @ pose[:3, 2]
    depth = np.where(surf > 0, z_cam, 0.0)
    H, W = camera.height, camera.width
    return (
        rgb.reshape(H, W, 3).astype(np.float32),
        depth.reshape(H, W).astype(np.float32),
        ident.reshape(H, W).astype(np.int32),
    )


def _grid(a0: float, a1: float, b0: float, b1: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.arange(a0 + step / 2, a1, step)
    b = np.arange(b0 + step / 2, b1, step)
    A, B = np.meshgrid(a, b, indexing="ij")
    return A.ravel(), B.ravel()


def box_points(b: Box, step: float) -> np.ndarray:
    """[M,3] points on the front (y-min), top and both side faces of a box."""
    lo, hi = b.lo, b.hi
    pts = []
    x, z = _grid(lo[0], hi[0], lo[2], hi[2], step)
    pts.append(np.stack([x, np.full_like(x, lo[1]), z], 1))
    x, y = _grid(lo[0], hi[0], lo[1], hi[1], step)
    pts.append(np.stack([x, y, np.full_like(x, hi[2])], 1))
    y, z = _grid(lo[1], hi[1], lo[2], hi[2], step)
    pts.append(np.stack([np.full_like(y, lo[0]), y, z], 1))
    pts.append(np.stack([np.full_like(y, hi[0]), y, z], 1))
    return np.concatenate(pts)


def map_gaussians(
    boxes: list[Box], step: float = 0.045, box_step: float = 0.03, opacity: float = 0.98
) -> Gaussians:
    """Gaussians on the wall, the floor (object id 0) and the boxes' visible faces."""
    x, z = _grid(ROOM_X[0], ROOM_X[1], ROOM_Z[0], ROOM_Z[1], step)
    wall = np.stack([x, np.full_like(x, WALL_Y), z], 1)
    x, y = _grid(ROOM_X[0], ROOM_X[1], FLOOR_Y[0], FLOOR_Y[1], step)
    floor = np.stack([x, y, np.zeros_like(x)], 1)
    parts = [(wall, 0, 11, 0.7 * step), (floor, 0, 12, 0.7 * step)]
    for b in boxes:
        parts.append((box_points(b, box_step), b.object_id, b.seed, 0.7 * box_step))
    means = np.concatenate([p for p, *_ in parts])
    n = len(means)
    logit = float(np.log(opacity / (1 - opacity)))
    return Gaussians(
        means=torch.tensor(means, dtype=torch.float32),
        log_radii=torch.tensor(
            np.log(np.concatenate([np.full(len(p), r) for p, _, _, r in parts])),
            dtype=torch.float32,
        ),
        opacity_logits=torch.full((n,), logit),
        colors=torch.tensor(
            np.concatenate([texture(p, s) for p, _, s, _ in parts]), dtype=torch.float32
        ),
        features=torch.zeros(n, 3),
        object_ids=torch.tensor(
            np.concatenate([np.full(len(p), i) for p, i, _, _ in parts]), dtype=torch.int64
        ),
    )


def true_pose() -> np.ndarray:
    """Camera at (0, 0, 1.2) looking at (0, 3, 0.5)."""
    return look_at_np(np.array([0.0, 0.0, 1.2]), np.array([0.0, 3.0, 0.5]))


def perturb(pose: np.ndarray, trans_m: float, rot_deg: float, seed: int = 0) -> np.ndarray:
    """pose @ exp(xi): a random direction, translation ``trans_m`` metres, rotation ``rot_deg``."""
    rng = np.random.default_rng(seed)
    t = rng.normal(size=3)
    w = rng.normal(size=3)
    xi = np.concatenate(
        [t / np.linalg.norm(t) * trans_m, w / np.linalg.norm(w) * np.deg2rad(rot_deg)]
    )
    return pose @ se3_exp(torch.tensor(xi, dtype=torch.float64)).numpy()


def observe(boxes: list[Box], pose: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Ray-cast observation as tensors: (rgb [H,W,3], depth [H,W], ids [H,W])."""
    rgb, depth, ids = raycast(boxes, pose)
    return torch.from_numpy(rgb), torch.from_numpy(depth), torch.from_numpy(ids)


def renderer():
    """The torch_reference renderer through the registry (tests never import gsg_plugins)."""
    from gsg_core.registry import default_registry

    reg = default_registry()
    return reg.create(
        "renderer", "torch_reference", reg.get("renderer", "torch_reference").config_cls()
    )


SMALL_CAMERA = Camera(fx=48.0, fy=48.0, cx=32.0, cy=24.0, width=64, height=48)
"""A coarser camera for the fast tests."""


def render_obs(renderer, gaussians: Gaussians, pose: np.ndarray, camera: Camera = CAMERA):
    """(rgb [H,W,3], depth [H,W]) of ``gaussians`` rendered at ``pose``; depth normalised by the
    silhouette where it exceeds 0.5 and 0 (invalid) elsewhere, like a sensor."""
    with torch.no_grad():
        o = renderer.render(
            gaussians,
            camera,
            torch.tensor(pose, dtype=torch.float32),
            outputs=frozenset({"color", "depth", "silhouette"}),
        )
    depth = torch.where(
        o.silhouette > 0.5, o.depth / o.silhouette.clamp_min(1e-6), torch.zeros_like(o.depth)
    )
    return o.color, depth
