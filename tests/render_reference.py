"""The dense float64 brute-force renderer every backend is tested against, and random test scenes.

Written independently of the backends: numpy, float64, one Gaussian at a time in depth order over
all pixels at once, with the contract's rules (gsg_core.rendering) spelled out literally.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gsg_core.gaussians import Gaussians
from gsg_core.geometry import invert_pose_np, look_at_np
from gsg_core.types import Camera

NEAR, ALPHA_MAX, ALPHA_MIN, T_MIN = 0.01, 0.99, 1.0 / 255.0, 1e-4


@dataclass
class BruteImages:
    """float64 numpy images of the brute-force renderer ([H,W,...]) and per-Gaussian flags ([N])."""

    color: np.ndarray
    depth: np.ndarray
    silhouette: np.ndarray
    feature: np.ndarray
    object_id: np.ndarray
    object_weight: np.ndarray
    second_weight: np.ndarray
    """Summed weight of the runner-up id (to skip near-ties when comparing object ids)."""
    visible: np.ndarray
    in_frustum: np.ndarray
    blended_pairs: int


def brute_force_render(
    g: Gaussians,
    camera: Camera,
    pose: np.ndarray,
    subset: np.ndarray | None = None,
    *,
    alpha_max: float = ALPHA_MAX,
    stop_before: bool = False,
) -> BruteImages:
    """Render with the contract's semantics in float64.

    ``stop_before`` switches to gsplat's termination rule (the Gaussian that would bring T to 1e-4
    or below does not contribute), ``alpha_max`` to gsplat's clamp: used only by the gsplat parity.
    """
    means = g.means.detach().double().cpu().numpy()
    radii = np.exp(g.log_radii.detach().double().cpu().numpy())
    opac = 1.0 / (1.0 + np.exp(-g.opacity_logits.detach().double().cpu().numpy()))
    colors = g.colors.detach().double().cpu().numpy()
    feats = g.features.detach().double().cpu().numpy()
    ids = g.object_ids.cpu().numpy()
    n = len(means)
    sel = np.ones(n, bool) if subset is None else np.asarray(subset, bool)
    T_cw = invert_pose_np(np.asarray(pose, np.float64))
    pc = means @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    H, W = camera.height, camera.width
    v, u = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
    T = np.ones((H, W))
    done = np.zeros((H, W), bool)
    color = np.zeros((H, W, 3))
    depth = np.zeros((H, W))
    sil = np.zeros((H, W))
    feat = np.zeros((H, W, 3))
    per_id: dict[int, np.ndarray] = {}
    count = np.zeros((H, W), np.int64)
    visible = np.zeros(n, bool)
    in_frustum = np.zeros(n, bool)
    order = sorted((i for i in range(n) if sel[i] and z[i] > NEAR), key=lambda i: (z[i], i))
    for i in order:
        px = camera.fx * pc[i, 0] / z[i] + camera.cx
        py = camera.fy * pc[i, 1] / z[i] + camera.cy
        in_frustum[i] = 0 <= px < W and 0 <= py < H
        sx, sy = radii[i] * camera.fx / z[i], radii[i] * camera.fy / z[i]
        gauss = np.exp(-((u - px) ** 2 / (2 * sx * sx) + (v - py) ** 2 / (2 * sy * sy)))
        a = np.minimum(alpha_max, opac[i] * gauss)
        m = (a >= ALPHA_MIN) & ~done
        if stop_before:
            stop = m & (T * (1 - a) <= T_MIN)
            m &= ~stop
            done |= stop
        w = np.where(m, a * T, 0.0)
        color += w[..., None] * colors[i]
        depth += w * z[i]
        sil += w
        feat += w[..., None] * feats[i]
        per_id.setdefault(int(ids[i]), np.zeros((H, W)))
        per_id[int(ids[i])] += w
        count += m
        visible[i] = bool(m.any())
        T = np.where(m, T * (1 - a), T)
        if not stop_before:
            done |= m & (T < T_MIN)
    if per_id:
        keys = sorted(per_id)
        stack = np.stack([per_id[k] for k in keys])  # [K,H,W]
        best = stack.argmax(0)  # first maximum = smallest id
        best_w = np.take_along_axis(stack, best[None], 0)[0]
        second = np.sort(stack, 0)[-2] if len(keys) > 1 else np.zeros((H, W))
        obj = np.where(count > 0, np.asarray(keys)[best], -1)
        obj_w = np.where(count > 0, best_w, 0.0)
    else:
        obj, obj_w, second = np.full((H, W), -1), np.zeros((H, W)), np.zeros((H, W))
    return BruteImages(
        color, depth, sil, feat, obj, obj_w, second, visible, in_frustum, int(count.sum())
    )


def random_pose(rng: np.random.Generator) -> np.ndarray:
    """A camera-to-world pose looking roughly at the origin from ~3 m."""
    eye = rng.normal(size=3)
    eye = 3.0 * eye / np.linalg.norm(eye)
    return look_at_np(eye, rng.normal(scale=0.1, size=3))


def random_scene(
    seed: int,
    n: int,
    camera: Camera,
    pose: np.ndarray,
    dtype: torch.dtype = torch.float32,
    n_ids: int = 4,
) -> Gaussians:
    """Gaussians built in the camera of ``pose`` and moved to the world.

    Most are in front with overlaps; some behind the camera or just in front of the near plane, some
    projecting outside or at the border, some tiny (0.05 px) and some huge (0.3 image widths) radii, opacities
    from nearly transparent to saturating the 0.99 clamp.
    """
    rng = np.random.default_rng(seed)
    W, H = camera.width, camera.height
    z = rng.uniform(0.5, 4.0, n)
    u = rng.uniform(-0.2, 1.2, n) * W
    v = rng.uniform(-0.2, 1.2, n) * H
    s_px = np.exp(rng.uniform(np.log(0.3), np.log(3.0), n))
    kind = rng.uniform(size=n)
    z = np.where(kind < 0.08, rng.uniform(-2.0, 0.02, n), z)  # behind / at the near plane
    s_px = np.where((kind >= 0.08) & (kind < 0.13), 0.05, s_px)  # tiny
    s_px = np.where((kind >= 0.14) & (kind < 0.16), 0.3 * W, s_px)  # huge
    on_border = (kind >= 0.16) & (kind < 0.24)
    u = np.where(on_border, rng.choice([0.0, W], n) + rng.normal(scale=1.0, size=n), u)
    dense = (kind >= 0.24) & (kind < 0.40)  # an opaque stack in one corner: T reaches 1e-4 there
    u = np.where(dense, rng.uniform(0.0, 0.3, n) * W, u)
    v = np.where(dense, rng.uniform(0.0, 0.3, n) * H, v)
    s_px = np.where(dense, rng.uniform(3.0, 6.0, n), s_px)
    zz = np.where(np.abs(z) < 1e-3, 1e-3, z)
    x = (u - camera.cx) * np.abs(zz) / camera.fx
    y = (v - camera.cy) * np.abs(zz) / camera.fy
    r = s_px * np.abs(zz) / camera.fx
    pc = np.stack([x, y, z], 1)
    pw = pc @ pose[:3, :3].T + pose[:3, 3]
    t = lambda a: torch.tensor(a, dtype=dtype)  # noqa: E731
    return Gaussians(
        means=t(pw),
        log_radii=t(np.log(r)),
        opacity_logits=t(rng.normal(scale=2.0, size=n) + np.where(dense, 5.0, 0.0)),
        colors=t(rng.uniform(0, 1, (n, 3))),
        features=t(rng.uniform(-1, 1, (n, 3))),
        object_ids=torch.tensor(rng.integers(0, n_ids, n), dtype=torch.int64),
    )


def small_camera(width: int = 40, height: int = 30) -> Camera:
    return Camera(
        fx=0.9 * width,
        fy=0.85 * width,
        cx=width / 2 + 0.3,
        cy=height / 2 - 0.2,
        width=width,
        height=height,
    )


def compare(out, ref: BruteImages, tol: float = 1e-4) -> dict[str, float]:
    """Max abs error of every float output; object ids must agree where the top id is clear."""
    errs = {}
    for name in ("color", "depth", "silhouette", "feature", "object_weight"):
        got = getattr(out, name).detach().double().cpu().numpy()
        errs[name] = float(np.abs(got - getattr(ref, name)).max()) if got.size else 0.0
    clear = (ref.object_weight - ref.second_weight) > 10 * tol
    got_id = out.object_id.cpu().numpy()
    errs["object_id_mismatch"] = float((got_id[clear] != ref.object_id[clear]).sum())
    errs["empty_mismatch"] = float(((got_id == -1) != (ref.object_id == -1)).sum())
    return errs
