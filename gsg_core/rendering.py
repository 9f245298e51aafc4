"""The renderer contract shared by every backend plugin.

A backend module exposes one function::

    render(gaussians, camera, pose, *, outputs=ALL_OUTPUTS, subset=None, **options) -> RenderOutput

that starts with :func:`check_render_inputs`, and its plugin factory returns a
:class:`BackendRenderer`: that function with the plugin's options bound, i.e. a ``Renderer``.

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

import dataclasses
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import torch

from gsg_core.errors import ConfigError, PluginLoadError, ShapeError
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
    """``outputs`` as a frozenset; ConfigError naming any name not in ``ALL_OUTPUTS``."""
    bad = set(outputs) - ALL_OUTPUTS
    if bad:
        raise ConfigError(f"unknown render outputs {sorted(bad)}; allowed: {sorted(ALL_OUTPUTS)}")
    return frozenset(outputs)


def check_render_inputs(
    backend: str,
    gaussians: Gaussians,
    pose: torch.Tensor,
    outputs: frozenset[str] | set[str],
    subset: torch.Tensor | None,
    *,
    device_type: str | None = None,
) -> tuple[frozenset[str], torch.Tensor | None]:
    """Validate the arguments of backend ``backend``'s ``render``; return (outputs, indices).

    gaussians: N Gaussians; on a device of type ``device_type`` ("cpu") when that is given.
    pose:      [4,4] floating camera-to-world.
    outputs:   names from ``ALL_OUTPUTS``.
    subset:    None, or [N] bool, the Gaussians to render.

    Returns ``outputs`` as a frozenset and the indices [K] int64 (on the Gaussians' device) of the
    subset's Gaussians, or None when ``subset`` is None (render all N). Raises ConfigError for an
    unknown output and ShapeError, naming the backend and the argument, for the rest.
    """
    outputs = check_outputs(outputs)
    if tuple(pose.shape) != (4, 4) or not torch.is_floating_point(pose):
        raise ShapeError(
            f"render ({backend}): pose must be a float [4,4] camera-to-world tensor, "
            f"got {pose.dtype} {list(pose.shape)}"
        )
    home = gaussians.means.device
    if device_type is not None and home.type != device_type:
        raise ShapeError(f"render ({backend}): Gaussians are on {home}, need {device_type}")
    if subset is None:
        return outputs, None
    n = len(gaussians)
    if subset.dtype != torch.bool or tuple(subset.shape) != (n,):
        raise ShapeError(
            f"render ({backend}): subset must be a [{n}] bool mask, "
            f"got {subset.dtype} {list(subset.shape)}"
        )
    return outputs, subset.to(home).nonzero().squeeze(1)


RenderFunction = Callable[..., RenderOutput]
"""A backend's ``render(gaussians, camera, pose, *, outputs, subset, **options)``."""


class BackendRenderer(Renderer):
    """A ``Renderer`` made of a backend's ``render`` function and the plugin's config dataclass.

    Every field of ``cfg`` is passed to ``render_fn`` as the keyword argument of the same name
    (``tile_size``, ``threads``, ...), so a backend's config lists exactly its ``render`` options.
    A field that ``render_fn`` does not take is a PluginLoadError when the renderer is built.
    """

    def __init__(self, name: str, render_fn: RenderFunction, cfg: Any) -> None:
        self.name = name
        """The plugin's name (``renderer.type``)."""
        self.cfg = cfg
        """The plugin's options (a dataclass instance)."""
        self._render_fn = render_fn
        self._options = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
        try:
            inspect.signature(render_fn).bind_partial(None, None, None, **self._options)
        except TypeError as exc:
            raise PluginLoadError(
                f"renderer '{name}': the options {sorted(self._options)} of "
                f"{type(cfg).__name__} do not fit {render_fn.__module__}.{render_fn.__qualname__}: {exc}"
            ) from None

    def render(self, gaussians, camera, pose, *, outputs=ALL_OUTPUTS, subset=None) -> RenderOutput:
        """:meth:`Renderer.render` (same arguments and types) with the plugin's options."""
        return self._render_fn(
            gaussians, camera, pose, outputs=outputs, subset=subset, **self._options
        )
