"""Renderer benchmark: a standard scene and the timing of forward and forward+backward.

Standard scene (seeded, so that everyone renders the same one), built at the 640x480 reference
camera (fx = fy = 512) in camera coordinates and drawn in this order from ``torch.Generator``
seeded with ``seed``:

- depth z ~ U(2, 6) m; pixel position u ~ U(-0.05, 1.05) * 640, v ~ U(-0.05, 1.05) * 480
  (110% of the image), turned into x, y at depth z;
- projected standard deviation s ~ log-uniform [1, 6] px at 640 width, world radius r = s z / 512;
- opacity logit ~ N(0, 1); colour ~ U(0, 1)^3; feature ~ U(-1, 1)^3; object id ~ U{0..15}.

Rendered with fx = fy = 0.8 W, cx = W/2, cy = H/2 and the identity pose (the view is the same at
every resolution). The backward is of a random weighted sum of every output image (weights seeded
with ``seed + 1``), with gradients to every Gaussian parameter and to the pose, through
``pose = I @ se3_exp(xi)`` as tracking does.
"""

from __future__ import annotations

import dataclasses
import math
import resource
import statistics
import time
from dataclasses import dataclass
from typing import Any

import torch

from gsg_core.errors import ConfigError
from gsg_core.gaussians import Gaussians
from gsg_core.geometry import se3_exp
from gsg_core.rendering import ALL_OUTPUTS, Renderer, RenderOutput
from gsg_core.types import Camera

REF_W, REF_H = 640, 480
REF_F = 0.8 * REF_W
N_IDS = 16


def standard_scene(n: int, width: int, height: int, seed: int = 0) -> tuple[Gaussians, Camera]:
    """The benchmark's Gaussians (camera = world coordinates) and camera (see module docstring)."""
    if n < 0 or width <= 0 or height <= 0:
        raise ConfigError(
            f"bench render: need n >= 0 and a positive size, got {n}, {width}x{height}"
        )
    gen = torch.Generator().manual_seed(seed)

    def uni(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=gen, dtype=torch.float64)

    z = uni(2.0, 6.0, n)
    u = uni(-0.05, 1.05, n) * REF_W
    v = uni(-0.05, 1.05, n) * REF_H
    s_px = torch.exp(uni(0.0, math.log(6.0), n))
    logit = torch.randn(n, generator=gen, dtype=torch.float64)
    colors = uni(0.0, 1.0, n, 3)
    feats = uni(-1.0, 1.0, n, 3)
    ids = torch.randint(0, N_IDS, (n,), generator=gen)
    x = (u - REF_W / 2) * z / REF_F
    y = (v - REF_H / 2) * z / REF_F
    g = Gaussians(
        means=torch.stack([x, y, z], 1).float(),
        log_radii=torch.log(s_px * z / REF_F).float(),
        opacity_logits=logit.float(),
        colors=colors.float(),
        features=feats.float(),
        object_ids=ids,
    )
    cam = Camera(0.8 * width, 0.8 * width, width / 2, height / 2, width, height)
    return g, cam


@dataclass
class RenderBenchResult:
    """What ``gsg bench render`` reports (times in milliseconds, over ``repeats`` runs)."""

    backend: str
    gaussians: int
    width: int
    height: int
    repeats: int
    threads: int
    """Threads the backend used (its own setting, else torch's intra-op threads)."""
    ms_first_call: float
    """The first forward+backward, including one-time work (JIT compilation, caches)."""
    ms_forward: float
    """Best forward of all outputs, with the parameters requiring grad (a training step's forward)."""
    ms_forward_median: float
    ms_forward_no_grad: float
    """Best forward under torch.no_grad (a render-only use such as visibility)."""
    ms_forward_backward: float
    """Best forward + backward of the weighted sum of all outputs, gradients to all parameters and the pose."""
    ms_forward_backward_median: float
    blended_pairs: int | None
    """(Gaussian, pixel) contributions of one render (None if the backend does not count them)."""
    pairs_per_s_forward_backward: float | None
    peak_rss_mb: float
    """Peak resident memory of the whole process so far (getrusage), MiB."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _loss(out: RenderOutput, weights: list[torch.Tensor]) -> torch.Tensor:
    imgs = [out.color, out.depth, out.silhouette, out.feature]
    return sum((w * o).sum() for w, o in zip(weights, imgs, strict=True))


def bench_render(
    renderer: Renderer, n: int, width: int, height: int, repeats: int = 5, seed: int = 0
) -> RenderBenchResult:
    """Time ``renderer`` (a Renderer from the registry) on the standard scene."""
    if repeats < 1:
        raise ConfigError(f"bench render: repeats must be >= 1, got {repeats}")
    g, cam = standard_scene(n, width, height, seed)
    gen = torch.Generator().manual_seed(seed + 1)
    weights = [
        torch.randn(height, width, 3, generator=gen),
        torch.randn(height, width, generator=gen),
        torch.randn(height, width, generator=gen),
        torch.randn(height, width, 3, generator=gen),
    ]
    params = [
        p.clone().requires_grad_(True)
        for p in (g.means, g.log_radii, g.opacity_logits, g.colors, g.features)
    ]
    gp = Gaussians(*params, g.object_ids)
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    eye = torch.eye(4, dtype=torch.float64)

    def step() -> tuple[float, float, RenderOutput]:
        for p in (*params, xi):
            p.grad = None
        t0 = time.perf_counter()
        out = renderer.render(gp, cam, eye @ se3_exp(xi), outputs=ALL_OUTPUTS)
        t1 = time.perf_counter()
        _loss(out, weights).backward()
        t2 = time.perf_counter()
        return (t1 - t0) * 1e3, (t2 - t0) * 1e3, out

    t_first = step()[1]
    fwd, both = [], []
    out = None
    for _ in range(repeats):
        f, b, out = step()
        fwd.append(f)
        both.append(b)
    nograd = []
    with torch.no_grad():
        for _ in range(repeats):
            t0 = time.perf_counter()
            renderer.render(g, cam, eye, outputs=ALL_OUTPUTS)
            nograd.append((time.perf_counter() - t0) * 1e3)
    pairs = out.blended_pairs if out is not None else None
    threads = getattr(renderer, "threads", None) or torch.get_num_threads()
    return RenderBenchResult(
        backend=renderer.name,
        gaussians=n,
        width=width,
        height=height,
        repeats=repeats,
        threads=int(threads),
        ms_first_call=t_first,
        ms_forward=min(fwd),
        ms_forward_median=statistics.median(fwd),
        ms_forward_no_grad=min(nograd),
        ms_forward_backward=min(both),
        ms_forward_backward_median=statistics.median(both),
        blended_pairs=pairs,
        pairs_per_s_forward_backward=(pairs / (min(both) / 1e3)) if pairs else None,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    )
