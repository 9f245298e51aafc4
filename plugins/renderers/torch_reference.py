"""``torch_reference``: the isotropic-Gaussian renderer in plain PyTorch, gradients by autograd.

Clear rather than fast: the ground truth the fast backends are tested against (besides the float64
brute-force renderer of the tests). Semantics are those of ``gsg_core.rendering``.

How it computes the front-to-back blend without a sequential loop: per 16x16 tile the Gaussians
whose cut-off box overlaps the tile are taken in increasing depth; for pixel p and Gaussian i,
``alpha[p,i]`` is evaluated densely, contributions below 1/255 are zeroed, and the transmittance
before i is ``T[p,i] = exp(exclusive_cumsum(log(1 - alpha[p,:])))``. Because T never grows, "stop
once T < 1e-4, the Gaussian that brings it below still contributes" is exactly the mask
``T[p,i] >= 1e-4``. Memory is O(tile pixels x Gaussians overlapping the tile) per tile.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gsg_core.errors import ConfigError
from gsg_core.gaussians import Gaussians
from gsg_core.geometry import invert_pose
from gsg_core.registry import PluginSpec
from gsg_core.rendering import (
    ALL_OUTPUTS,
    ALPHA_MAX,
    ALPHA_MIN,
    NEAR,
    T_MIN,
    BackendRenderer,
    RenderOutput,
    check_render_inputs,
)
from gsg_core.types import Camera


@dataclass
class TorchReferenceConfig:
    """Options of the pure-PyTorch reference renderer (none change the result)."""

    tile_size: int = 16
    """Side of the square pixel tiles the image is processed in (memory/speed only)."""

    def __post_init__(self) -> None:
        if self.tile_size < 1:
            raise ConfigError(f"renderer.tile_size must be >= 1, got {self.tile_size}")


def cutoff_extent(opacity: torch.Tensor) -> torch.Tensor:
    """[K] how many projected standard deviations a Gaussian of opacity o reaches before
    o*exp(-d²/2) falls below 1/255: sqrt(2 ln(255 o)), 0 where o < 1/255 (never contributes)."""
    return torch.sqrt(2.0 * torch.log((opacity / ALPHA_MIN).clamp_min(1.0)))


def _tile_weights(
    u: torch.Tensor,
    v: torch.Tensor,
    px: torch.Tensor,
    py: torch.Tensor,
    sx: torch.Tensor,
    sy: torch.Tensor,
    opac: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Blend weights w [P,n] and the contribution mask [P,n] of n depth-sorted Gaussians at P
    pixel centres (u, v) [P]."""
    du = u[:, None] - px[None, :]  # [P,n]
    dv = v[:, None] - py[None, :]
    q = du * du / (2 * sx * sx)[None] + dv * dv / (2 * sy * sy)[None]
    alpha = (opac[None] * torch.exp(-q)).clamp(max=ALPHA_MAX)
    ok = (alpha >= ALPHA_MIN).detach()
    alpha = torch.where(ok, alpha, torch.zeros_like(alpha))
    log_1m = torch.log1p(-alpha)
    T = torch.exp(torch.cumsum(log_1m, dim=1) - log_1m)  # exclusive product of (1 - alpha)
    contrib = (ok & (T >= T_MIN)).detach()
    return torch.where(contrib, alpha * T, torch.zeros_like(alpha)), contrib


def render(gaussians: Gaussians, camera: Camera, pose: torch.Tensor, *,
           outputs: frozenset[str] = ALL_OUTPUTS, subset: torch.Tensor | None = None,
           tile_size: int = 16) -> RenderOutput:  # fmt: skip
    """Render ``gaussians`` from camera-to-world ``pose`` [4,4]; see ``gsg_core.rendering``.

    Images come out in the dtype of ``gaussians.means`` (float32 normally, float64 for gradcheck).
    """
    outputs, idx = check_render_inputs("torch_reference", gaussians, pose, outputs, subset)
    dev, dtype = gaussians.means.device, gaussians.means.dtype
    n_all = len(gaussians)
    H, W = camera.height, camera.width

    def take(t: torch.Tensor) -> torch.Tensor:
        return t if idx is None else t[idx]

    # world -> camera with plain torch ops, so autograd reaches the pose
    T_cw = invert_pose(pose).to(dtype)
    pc = take(gaussians.means) @ T_cw[:3, :3].transpose(0, 1) + T_cw[:3, 3]  # [K,3]
    z = pc[:, 2]
    front = z > NEAR
    zs = torch.where(front, z, torch.ones_like(z))  # culled ones must not divide by <= 0
    px = camera.fx * pc[:, 0] / zs + camera.cx
    py = camera.fy * pc[:, 1] / zs + camera.cy
    r = take(gaussians.log_radii).exp()
    sx = r * camera.fx / zs
    sy = r * camera.fy / zs
    opac = torch.sigmoid(take(gaussians.opacity_logits))
    colors, features = take(gaussians.colors), take(gaussians.features)
    obj_ids = take(gaussians.object_ids)

    in_frustum_k = front & (px >= 0) & (px < W) & (py >= 0) & (py < H)
    with torch.no_grad():
        ext = cutoff_extent(opac) * (1 + 1e-4) + 1e-4
        x_lo, x_hi = px - ext * sx, px + ext * sx
        y_lo, y_hi = py - ext * sy, py + ext * sy
        live = front & (opac >= ALPHA_MIN) & (x_hi >= 0.5) & (x_lo <= W - 0.5)
        live &= (y_hi >= 0.5) & (y_lo <= H - 0.5)
        live_idx = live.nonzero().squeeze(1)
        order = live_idx[torch.sort(z[live_idx], stable=True).indices]  # front to back

    ts = tile_size
    nty, ntx = -(-H // ts), -(-W // ts)
    ly, lx = torch.meshgrid(
        torch.arange(ts, device=dev, dtype=dtype),
        torch.arange(ts, device=dev, dtype=dtype),
        indexing="ij",
    )
    ly, lx = ly.reshape(-1), lx.reshape(-1)  # [P] local pixel offsets
    want_obj = "object_id" in outputs
    need_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (px, py, sx, sy, opac, z, colors, features)
    )
    visible_k = torch.zeros(len(z), dtype=torch.bool, device=dev)
    tiles: list[torch.Tensor] = []  # per tile [P, 8]: color 3, depth, silhouette, feature 3
    tile_obj: list[tuple[torch.Tensor, torch.Tensor]] = []
    for ty in range(nty):
        for tx in range(ntx):
            x0, y0 = tx * ts, ty * ts
            u = lx + (x0 + 0.5)
            v = ly + (y0 + 0.5)
            with torch.no_grad():
                o = order
                hit = (x_hi[o] >= x0 + 0.5) & (x_lo[o] <= x0 + ts - 0.5)
                hit &= (y_hi[o] >= y0 + 0.5) & (y_lo[o] <= y0 + ts - 0.5)
                sel = o[hit]
            if len(sel) == 0:
                tiles.append(torch.zeros(ts * ts, 8, dtype=dtype, device=dev))
                if want_obj:
                    tile_obj.append(
                        (
                            torch.full((ts * ts,), -1, dtype=torch.int64, device=dev),
                            torch.zeros(ts * ts, dtype=dtype, device=dev),
                        )
                    )
                continue
            with torch.no_grad():
                w, contrib = _tile_weights(u, v, px[sel], py[sel], sx[sel], sy[sel], opac[sel])
            if need_grad:
                # keep only the Gaussians that contribute somewhere in the tile and redo the tile
                # with autograd on those: same result (the others have weight 0 at every pixel and
                # change no transmittance before a pixel stops), far less memory kept for backward
                keep = contrib.any(0)
                sel = sel[keep]
                w, contrib = _tile_weights(u, v, px[sel], py[sel], sx[sel], sy[sel], opac[sel])
            chans = torch.cat(
                [colors[sel], z[sel, None], torch.ones_like(z[sel, None]), features[sel]], 1
            )  # [n,8]
            tiles.append(w @ chans)
            visible_k[sel] |= contrib.any(0)
            if want_obj:
                with torch.no_grad():
                    uniq, inv = torch.unique(obj_ids[sel], sorted=True, return_inverse=True)
                    acc = torch.zeros(ts * ts, len(uniq), dtype=dtype, device=dev)
                    acc.index_add_(1, inv, w.detach())
                    best_w, best = acc.max(1)  # first maximum: the smallest id on ties
                    any_c = contrib.any(1)
                    tile_obj.append(
                        (
                            torch.where(any_c, uniq[best], torch.full_like(uniq[best], -1)),
                            torch.where(any_c, best_w, torch.zeros_like(best_w)),
                        )
                    )

    def assemble(parts: list[torch.Tensor]) -> torch.Tensor:
        """Per-tile [P, ...] list (row-major over tiles) -> [H, W, ...]."""
        t = torch.stack(parts).reshape(nty, ntx, ts, ts, *parts[0].shape[1:])
        t = t.transpose(1, 2).reshape(nty * ts, ntx * ts, *parts[0].shape[1:])
        return t[:H, :W]

    img = assemble(tiles)  # [H,W,8]
    out = RenderOutput()
    if "color" in outputs:
        out.color = img[..., 0:3]
    if "depth" in outputs:
        out.depth = img[..., 3]
    if "silhouette" in outputs:
        out.silhouette = img[..., 4]
    if "feature" in outputs:
        out.feature = img[..., 5:8]
    if want_obj:
        out.object_id = assemble([a for a, _ in tile_obj])
        out.object_weight = assemble([b for _, b in tile_obj]).detach()
    visible = torch.zeros(n_all, dtype=torch.bool, device=dev)
    in_frustum = torch.zeros(n_all, dtype=torch.bool, device=dev)
    sel = slice(None) if idx is None else idx
    visible[sel] = visible_k
    in_frustum[sel] = in_frustum_k.detach()
    out.visible, out.in_frustum = visible, in_frustum
    return out


def create(cfg: TorchReferenceConfig) -> BackendRenderer:
    """The plugin's product: :func:`render` with the configured tile size."""
    return BackendRenderer("torch_reference", render, cfg)


PLUGIN_SPECS = [
    PluginSpec(
        "torch_reference",
        "renderer",
        TorchReferenceConfig,
        create,
        "pure-PyTorch isotropic Gaussian renderer (autograd; slow, the ground truth for tests)",
    )
]
