"""``gsplat``: the CUDA renderer, on gsplat's tile rasterizer (``pip install 'gsg[cuda]'``).

gsplat's high-level ``rasterization()`` projects 3D covariances with the EWA Jacobian (an
isotropic Gaussian off the optical axis becomes an ellipse larger than r f / z), adds a 0.3 px
blur (``eps2d``) and cuts at 3 sigma; none of that is the contract of ``gsg_core.rendering``. So
this backend does the contract's projection itself in torch (centre, s = r f / z, the 1/255 cut-off
radius) and hands gsplat's lower-level ``isect_tiles`` / ``isect_offset_encode`` /
``rasterize_to_pixels`` the 2D means, the axis-aligned conics (1/s_x², 0, 1/s_y²), and the
channels colour | depth z | feature (one pass: the depth channel is Σ w_i z_i directly, gsg's
depth; gsplat's own "ED" mode would be that divided by the alpha). Gradients come from gsplat's
backward and then autograd through the projection, so the pose gets its gradient like elsewhere.

Two rules of gsplat's CUDA kernel cannot be changed from outside and differ from the contract:
alpha is clamped at 0.999 (contract 0.99), and the Gaussian that would bring the transmittance to
1e-4 or below is not blended (contract: it still contributes). Both only matter under nearly opaque
stacks; the parity tests compare against the brute force run with gsplat's two rules, and the
gradients against ``torch_reference`` on scenes where the two rule sets give the same image.

Object ids: per chunk of 32 ids, one extra rasterization of one-hot channels under no_grad.
``visible``: one extra rasterization of a constant channel and its gradient (= Σ_p w_ip per
Gaussian). ``blended_pairs`` is not counted (None).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gsg_core.errors import ConfigError
from gsg_core.gaussians import Gaussians
from gsg_core.geometry import invert_pose
from gsg_core.registry import Availability, PluginSpec, requires_modules
from gsg_core.rendering import (
    ALL_OUTPUTS,
    ALPHA_MIN,
    NEAR,
    BackendRenderer,
    RenderOutput,
    check_render_inputs,
)
from gsg_core.types import Camera

ID_CHUNK = 32
"""Object ids rendered per extra pass (a channel count gsplat's kernels are compiled for)."""


@dataclass
class GsplatConfig:
    """Options of the gsplat CUDA renderer."""

    tile_size: int = 16
    """Tile side of gsplat's rasterizer, pixels."""
    device: str = "cuda"
    """CUDA device to render on; Gaussians elsewhere are copied there and results copied back."""

    def __post_init__(self) -> None:
        if self.tile_size not in (8, 16, 32):
            raise ConfigError(f"renderer.tile_size must be 8, 16 or 32, got {self.tile_size}")


def available() -> Availability:
    if not torch.cuda.is_available():
        return Availability(
            False, "CUDA is not available here (torch.cuda.is_available() is False)"
        )
    return requires_modules("gsplat", extra="cuda")()


def _two_component_radii() -> bool:
    """gsplat >= 1.5 takes per-axis radii [..., N, 2]; earlier versions one radius [..., N]."""
    import gsplat

    try:
        major, minor = (int(x) for x in gsplat.__version__.split(".")[:2])
    except ValueError:
        return True
    return (major, minor) >= (1, 5)


def render(gaussians: Gaussians, camera: Camera, pose: torch.Tensor, *,
           outputs: frozenset[str] = ALL_OUTPUTS, subset: torch.Tensor | None = None,
           tile_size: int = 16, device: str = "cuda") -> RenderOutput:  # fmt: skip
    """Render ``gaussians`` from camera-to-world ``pose`` [4,4]; see ``gsg_core.rendering`` and the
    module docstring for gsplat's two deviations. Results are on the Gaussians' device."""
    from gsplat import isect_offset_encode, isect_tiles, rasterize_to_pixels

    outputs, idx = check_render_inputs("gsplat", gaussians, pose, outputs, subset)
    n_all = len(gaussians)
    home = gaussians.means.device
    dev = torch.device(device)

    def take(t: torch.Tensor) -> torch.Tensor:
        return (t if idx is None else t[idx]).to(dev, torch.float32)

    W, H, ts = camera.width, camera.height, tile_size
    T_cw = invert_pose(pose.to(dev)).to(torch.float32)
    pc = take(gaussians.means) @ T_cw[:3, :3].transpose(0, 1) + T_cw[:3, 3]
    z = pc[:, 2]
    front = z > NEAR
    zs = torch.where(front, z, torch.ones_like(z))
    px = camera.fx * pc[:, 0] / zs + camera.cx
    py = camera.fy * pc[:, 1] / zs + camera.cy
    r = take(gaussians.log_radii).exp()
    sx, sy = r * camera.fx / zs, r * camera.fy / zs
    opac = torch.sigmoid(take(gaussians.opacity_logits))
    in_frustum_k = front & (px >= 0) & (px < W) & (py >= 0) & (py < H)
    k = px.shape[0]
    with torch.no_grad():
        ext = torch.sqrt(2.0 * torch.log((opac / ALPHA_MIN).clamp_min(1.0)))
        rx, ry = ext * sx + 1.0, ext * sy + 1.0  # +1 px: conservative for pixel centres
        live = front & (opac >= ALPHA_MIN) & (px + rx >= 0) & (px - rx <= W) & (py + ry >= 0)
        live &= py - ry <= H
        big = float(4 * max(W, H) + 16)  # gsplat clamps tile ranges; keep int32 sane
        radii = torch.stack([rx.clamp(max=big), ry.clamp(max=big)], -1).ceil().to(torch.int32)
        radii = torch.where(live[:, None], radii, torch.zeros_like(radii))
        n_live = int(live.sum())
        if not _two_component_radii():
            radii = radii.max(-1).values
        means2d_d = torch.stack([px, py], -1)[None]
        _, isect_ids, flatten_ids = isect_tiles(
            means2d_d.contiguous(),
            radii[None].contiguous(),
            zs[None].contiguous(),
            ts,
            -(-W // ts),
            -(-H // ts),
        )
        offsets = isect_offset_encode(isect_ids, 1, -(-W // ts), -(-H // ts))

    if n_live == 0:
        return _empty(n_all, H, W, outputs, home, in_frustum_k.detach(), idx)
    means2d = torch.stack([px, py], -1)[None]
    conics = torch.stack([1.0 / (sx * sx), torch.zeros_like(sx), 1.0 / (sy * sy)], -1)[None]
    chans = torch.cat(
        [
            take(gaussians.colors),
            z[:, None],
            take(gaussians.features),
            torch.zeros_like(z)[:, None],
        ],
        1,
    )[None]  # [1,K,8]: 8 is a channel count gsplat compiles for

    def raster(colors: torch.Tensor, m2d=means2d, con=conics, op=opac):
        return rasterize_to_pixels(m2d, con, colors, op[None], W, H, ts, offsets, flatten_ids)

    img, alpha = raster(chans)
    out = RenderOutput()
    if "color" in outputs:
        out.color = img[0, ..., 0:3].to(home)
    if "depth" in outputs:
        out.depth = img[0, ..., 3].to(home)
    if "silhouette" in outputs:
        out.silhouette = alpha[0, ..., 0].to(home)
    if "feature" in outputs:
        out.feature = img[0, ..., 4:7].to(home)
    d_args = {"m2d": means2d.detach(), "con": conics.detach(), "op": opac.detach()}
    with torch.enable_grad():  # per-Gaussian summed weight = d(sum of a constant channel)/d channel
        ones = torch.ones(1, k, 1, device=dev, requires_grad=True)
        (gw,) = torch.autograd.grad(raster(ones, **d_args)[0].sum(), ones)
    visible_k = gw[0, :, 0] > 0
    if "object_id" in outputs:
        out.object_id, out.object_weight = _object_ids(
            gaussians.object_ids if idx is None else gaussians.object_ids[idx],
            raster,
            d_args,
            alpha[0, ..., 0].detach() > 0,
            dev,
        )
        out.object_id, out.object_weight = out.object_id.to(home), out.object_weight.to(home)
    out.visible = torch.zeros(n_all, dtype=torch.bool, device=home)
    out.in_frustum = torch.zeros(n_all, dtype=torch.bool, device=home)
    sel = slice(None) if idx is None else idx
    out.visible[sel] = visible_k.to(home)
    out.in_frustum[sel] = in_frustum_k.detach().to(home)
    return out


def _empty(n_all, H, W, outputs, home, in_frustum_k, idx) -> RenderOutput:
    """Nothing survives culling: empty images (no gradient to give)."""
    z = lambda *s: torch.zeros(*s, device=home)  # noqa: E731
    out = RenderOutput(
        color=z(H, W, 3) if "color" in outputs else None,
        depth=z(H, W) if "depth" in outputs else None,
        silhouette=z(H, W) if "silhouette" in outputs else None,
        feature=z(H, W, 3) if "feature" in outputs else None,
    )
    if "object_id" in outputs:
        out.object_id = torch.full((H, W), -1, dtype=torch.int64, device=home)
        out.object_weight = z(H, W)
    out.visible = torch.zeros(n_all, dtype=torch.bool, device=home)
    out.in_frustum = torch.zeros(n_all, dtype=torch.bool, device=home)
    out.in_frustum[slice(None) if idx is None else idx] = in_frustum_k.to(home)
    return out


@torch.no_grad()
def _object_ids(ids, raster, d_args, covered, dev) -> tuple[torch.Tensor, torch.Tensor]:
    """Dominant id per pixel: one-hot channels in chunks of ID_CHUNK ids, running max (ids sorted
    ascending and a strict comparison, so ties go to the smallest id)."""
    ids = ids.to(dev)
    uniq, inv = torch.unique(ids, sorted=True, return_inverse=True)
    H, W = covered.shape
    best_w = torch.zeros(H, W, device=dev)
    best = torch.full((H, W), -1, dtype=torch.int64, device=dev)
    for c0 in range(0, len(uniq), ID_CHUNK):
        local = inv - c0
        inside = (local >= 0) & (local < ID_CHUNK)
        onehot = torch.zeros(len(ids), ID_CHUNK, device=dev)
        onehot[inside.nonzero().squeeze(1), local[inside]] = 1.0
        acc = raster(onehot[None], **d_args)[0][0]  # [H,W,ID_CHUNK]
        w, j = acc.max(-1)  # first maximum within the chunk = smallest id
        better = w > best_w
        best_w = torch.where(better, w, best_w)
        best = torch.where(better, uniq[(c0 + j).clamp(max=len(uniq) - 1)], best)
    best = torch.where(covered & (best_w > 0), best, torch.full_like(best, -1))
    return best, torch.where(best >= 0, best_w, torch.zeros_like(best_w))


def create(cfg: GsplatConfig) -> BackendRenderer:
    """The plugin's product: :func:`render` with the configured tile size and device. Imports
    gsplat, so that one that fails to load fails here, before anything renders."""
    import gsplat  # noqa: F401

    return BackendRenderer("gsplat", render, cfg)


PLUGIN_SPECS = [
    PluginSpec(
        "gsplat",
        "renderer",
        GsplatConfig,
        create,
        "CUDA renderer on gsplat's tile rasterizer (contract projection, gsplat blending)",
        available=available,
    )
]
