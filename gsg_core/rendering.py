"""The renderer contract shared by every backend plugin.

A backend module exposes one function::

    render(gaussians, camera, pose, *, outputs=ALL_OUTPUTS, subset=None) -> RenderOutput

and its plugin factory returns an object with that ``render`` method (see ``Renderer``).

Semantics (identical across backends, checked against a float64 brute-force renderer in the tests):
- Gaussians are transformed into the camera by ``inv(pose)``; a Gaussian with camera depth
  z <= ``NEAR`` is culled. Pixel (u, v) has its centre at (u + 0.5, v + 0.5).
- Projected centre p = (fx x/z + cx, fy y/z + cy), projected standard deviation s = r fx / z
  (isotropic; fy is used for the v axis: the 2D Gaussian is exp(-(du²/(2 s_x²) + dv²/(2 s_y²)))
  with s_x = r fx / z, s_y = r fy / z).
- alpha_i = min(0.99, sigmoid(opacity_logit_i) * g_i); contributions with alpha_i < 1/255 are
  skipped; blending is front to back in increasing camera depth z of the centres; a pixel stops
  once its transmittance T falls below 1e-4 (the Gaussian that brings it below still contributes).
- weight w_i = alpha_i * T_i. Colour = sum w_i c_i, depth = sum w_i z_i, silhouette = sum w_i,
  feature = sum w_i e_i (no background colour, no normalisation).
- object_id: the id with the largest summed weight at the pixel (-1 where nothing contributes),
  object_weight its summed weight. Not differentiable.
- visible[i]: Gaussian i contributed to at least one pixel; in_frustum[i]: z > NEAR and its centre
  projects inside the image.
- Gradients flow to every float parameter of ``gaussians`` and to ``pose`` when they require grad.
- ``subset`` [N] bool renders only those Gaussians (e.g. one object) without copying the map.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

from gsg_core.gaussians import Gaussians
from gsg_core.types import Camera

NEAR = 0.01
"""Gaussians with camera depth at or below this (metres) are culled."""
ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_MIN = 1e-4

ALL_OUTPUTS = frozenset({"color", "depth", "silhouette", "feature", "object_id"})


@dataclass
class RenderOutput:
    """Rendered images (H, W from the camera); fields not requested in ``outputs`` are None.

    Images are float32 (``torch_reference`` keeps the Gaussians' dtype, e.g. float64 for
    gradcheck). Backends and their measured speed: docs/renderer.md.

    color:         [H,W,3] float32
    depth:         [H,W]   float32 expected camera depth sum w_i z_i (not normalised)
    silhouette:    [H,W]   float32 accumulated weight sum w_i
    feature:       [H,W,3] float32 instance feature
    object_id:     [H,W]   int64 dominant object id, -1 where empty
    object_weight: [H,W]   float32 weight of that object
    visible:       [N]     bool, contributed to any pixel
    in_frustum:    [N]     bool
    blended_pairs: number of (Gaussian, pixel) contributions, for benchmarks (None: not counted)
    """

    color: torch.Tensor | None = None
    depth: torch.Tensor | None = None
    silhouette: torch.Tensor | None = None
    feature: torch.Tensor | None = None
    object_id: torch.Tensor | None = None
    object_weight: torch.Tensor | None = None
    visible: torch.Tensor | None = None
    in_frustum: torch.Tensor | None = None
    blended_pairs: int | None = None


class Renderer(Protocol):
    """What a renderer plugin's factory returns."""

    name: str

    def render(
        self,
        gaussians: Gaussians,
        camera: Camera,
        pose: torch.Tensor,
        *,
        outputs: frozenset[str] = ALL_OUTPUTS,
        subset: torch.Tensor | None = None,
    ) -> RenderOutput:
        """Render ``gaussians`` seen from ``pose`` ([4,4] camera-to-world, float32 or float64)."""
        ...


def check_outputs(outputs: frozenset[str] | set[str]) -> frozenset[str]:
    from gsg_core.errors import ConfigError

    bad = set(outputs) - ALL_OUTPUTS
    if bad:
        raise ConfigError(f"unknown render outputs {sorted(bad)}; allowed: {sorted(ALL_OUTPUTS)}")
    return frozenset(outputs)
