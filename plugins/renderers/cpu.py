"""``cpu``: the fast CPU renderer (tiles, culling, per-tile depth order, analytic backward, threads).

Why numba: it installs from wheels on every platform torch does (Linux, macOS, Windows; x86 and
ARM), needs no compiler at install time and no manual step, and compiles the kernels on first use
(``cache=True`` keeps the machine code in ``__pycache__``, so later processes start at once). A torch
C++ extension would need a C++ toolchain matching torch's ABI on the user's machine; a pure torch
tile renderer is 10-20x slower than the targets. numba is a core dependency of gsg;
without it ``available()`` says so and ``renderer.type: auto`` falls
back to ``torch_reference``. ``available()`` reads numba's version without importing it (listing
the plugins stays cheap); building the renderer imports it, so a numba that fails to load is a
PluginUnavailableError before anything renders.

Split of work (semantics: ``gsg_core.rendering``):
- torch (autograd): world -> camera with the inverse pose only, so the pose gradient is autograd's.
- numba (``_cpu_kernels``), wrapped in one ``torch.autograd.Function`` on camera-space Gaussians:
  projection, s = r f / z, sigmoid and culling; the stable depth sort (numpy); binning into tiles;
  the forward blend (saves each pixel's final transmittance and last contributor); the analytic
  backward (back to front, recovering T by division; each worker sums its tiles' gradients per
  Gaussian, the workers' sums are added in a fixed order: no atomics, deterministic for a given
  thread count); the chain rule back through projection and sigmoid. The pixel loops are float32
  and vectorised (16-pixel chunks of tile rows, branch-free alpha masks).
- object ids: per tile the ids of its Gaussians mapped to 0..k-1; each pixel accumulates the
  weight of each, the argmax is taken at the end of the tile (only when requested).
"""

from __future__ import annotations

import importlib.metadata as md
import os
import threading
from dataclasses import dataclass

import numpy as np
import torch

from gsg_core.errors import ConfigError, PluginUnavailableError
from gsg_core.gaussians import Gaussians
from gsg_core.geometry import invert_pose
from gsg_core.registry import Availability, PluginSpec, requires_modules
from gsg_core.rendering import ALL_OUTPUTS, BackendRenderer, RenderOutput, check_render_inputs
from gsg_core.types import Camera


@dataclass
class CpuRendererConfig:
    """Options of the numba CPU renderer. ``threads`` changes the order in which the backward pass
    sums gradients, so runs with different thread counts differ in the last bits, which mapping
    then amplifies (e.g. 29.00 vs 28.80 dB after 3 frames at 64x48); set it to compare runs
    across machines."""

    tile_size: int = 16
    """Side of the square pixel tiles (work unit of the threads)."""
    threads: int = 0
    """Threads for the kernels; 0 = every core numba sees (NUMBA_NUM_THREADS)."""

    def __post_init__(self) -> None:
        if not 4 <= self.tile_size <= 64:
            raise ConfigError(f"renderer.tile_size must be in [4, 64], got {self.tile_size}")
        if self.threads < 0:
            raise ConfigError(f"renderer.threads must be >= 0, got {self.threads}")


def available() -> Availability:
    """numba >= 0.58 is installed (found on the path, its version read from its metadata)."""
    found = requires_modules("numba")()
    if not found.ok:
        return Availability(False, f"{found.reason} (pip install numba)")
    try:
        version = md.version("numba")
        major, minor = (int(x) for x in version.split(".")[:2])
    except (md.PackageNotFoundError, ValueError) as exc:
        return Availability(False, f"cannot read numba's version: {type(exc).__name__}: {exc}")
    if (major, minor) < (0, 58):
        return Availability(False, f"numba {version} is too old, need >= 0.58")
    return Availability(True)


_LOCK = threading.Lock()
"""Serialises kernel calls: numba's workqueue threading layer must not be entered concurrently.
(numba's parallel chunk-size setting is left at its default: smaller chunks measured 2x slower.)"""


def _numba():
    """numba, with the threading layer chosen before anything launches its thread pool."""
    import numba

    if "NUMBA_THREADING_LAYER" not in os.environ and numba.config.THREADING_LAYER == "default":
        # GNU OpenMP workers busy-wait after each parallel region; on a small shared machine that
        # starves the main thread's torch ops (measured: 2-5x slower render steps on 2 cores).
        # workqueue threads sleep. Takes effect if no numba parallel code ran before in the process.
        numba.config.THREADING_LAYER = "workqueue"
    return numba


def _kernels():
    _numba()
    from gsg_plugins.renderers import _cpu_kernels

    return _cpu_kernels


class _Rasterize(torch.autograd.Function):
    """Camera-space Gaussians -> images; backward analytic, through projection and sigmoid.

    Inputs: pc [K,3], log_r [K], logit [K], colors [K,3], features [K,3] float32, ids [K] int64,
    meta = (camera, tile size, want object ids). Outputs: color [H,W,3], depth [H,W],
    silhouette [H,W], feature [H,W,3] (differentiable), then object_id, object_weight [H,W],
    visible [K], in_frustum [K], blended pairs (not differentiable).
    """

    @staticmethod
    def forward(ctx, pc, log_r, logit, colors, features, ids, meta):
        K = _kernels()
        cam, ts, want_obj = meta
        W, H = cam.width, cam.height
        a_pc, a_lr, a_lo, a_col, a_feat = (
            t.detach().contiguous().numpy() for t in (pc, log_r, logit, colors, features)
        )
        with _LOCK:  # every kernel below is parallel (prange)
            n_threads = _numba().get_num_threads()
            px, py, ax, ay, opac, rect, in_frustum = K.project(
                a_pc, a_lr, a_lo, cam.fx, cam.fy, cam.cx, cam.cy, W, H
            )
            live = np.flatnonzero(rect[:, 0] <= rect[:, 1])
            order = live[np.argsort(a_pc[live, 2], kind="stable")]  # front to back, ties by index
            gpx, gpy, gax, gay, gop, grect, chans, gids = K.gather(
                order, a_pc, px, py, ax, ay, opac, rect, a_col, a_feat, ids.numpy()
            )
            offsets, lists = K.bin_gaussians(grect, W, H, ts)
            color, depth, sil, feat, t_final, last, obj_id, obj_w, vis, pairs = K.forward(
                gpx,
                gpy,
                gax,
                gay,
                gop,
                chans,
                gids,
                want_obj,
                grect,
                offsets,
                lists,
                W,
                H,
                ts,
                n_threads,
            )
        ctx.saved = (
            a_pc,
            a_lr,
            a_lo,
            order,
            gpx,
            gpy,
            gax,
            gay,
            gop,
            chans,
            grect,
            offsets,
            lists,
            t_final,
            last,
        )
        ctx.meta = meta
        visible = np.zeros(len(a_pc), np.bool_)
        visible[order[vis.view(np.bool_)]] = True
        extras = [
            torch.from_numpy(obj_id),
            torch.from_numpy(obj_w),
            torch.from_numpy(visible),
            torch.from_numpy(in_frustum.view(np.bool_)),
            torch.tensor(int(pairs)),
        ]
        ctx.mark_non_differentiable(*extras)
        imgs = [torch.from_numpy(a) for a in (color, depth, sil, feat)]
        return (*imgs, *extras)

    @staticmethod
    def backward(ctx, g_color, g_depth, g_sil, g_feat, *_):
        K = _kernels()
        (
            a_pc,
            a_lr,
            a_lo,
            order,
            gpx,
            gpy,
            gax,
            gay,
            gop,
            chans,
            grect,
            offsets,
            lists,
            t_final,
            last,
        ) = ctx.saved
        cam, ts, _ = ctx.meta
        W, H = cam.width, cam.height

        def arr(g: torch.Tensor | None, *shape: int) -> np.ndarray:
            if g is None:
                return np.zeros(shape, np.float32)
            return g.detach().to(torch.float32).contiguous().numpy()

        gc, gd, gs, gf = (
            arr(g_color, H, W, 3),
            arr(g_depth, H, W),
            arr(g_sil, H, W),
            arr(g_feat, H, W, 3),
        )
        with _LOCK:
            grads = K.backward(
                gpx,
                gpy,
                gax,
                gay,
                gop,
                chans,
                grect,
                offsets,
                lists,
                W,
                H,
                ts,
                gc,
                gd,
                gs,
                gf,
                t_final,
                last,
                _numba().get_num_threads(),
            )
            d = K.chain(order, grads, a_pc, a_lr, a_lo, cam.fx, cam.fy, len(a_pc))
        return (*(torch.from_numpy(x) for x in d), None, None)


def _set_threads(threads: int) -> int:
    numba = _numba()

    n = (
        numba.config.NUMBA_NUM_THREADS
        if threads == 0
        else min(threads, numba.config.NUMBA_NUM_THREADS)
    )
    numba.set_num_threads(n)
    return n


def render(gaussians: Gaussians, camera: Camera, pose: torch.Tensor, *,
           outputs: frozenset[str] = ALL_OUTPUTS, subset: torch.Tensor | None = None,
           tile_size: int = 16, threads: int = 0) -> RenderOutput:  # fmt: skip
    """Render ``gaussians`` from camera-to-world ``pose`` [4,4]; see ``gsg_core.rendering``.

    Images are float32 whatever the input dtype (the kernels are float64 inside).
    """
    outputs, idx = check_render_inputs("cpu", gaussians, pose, outputs, subset, device_type="cpu")
    n_all = len(gaussians)
    _set_threads(threads)
    f32 = torch.float32

    def take(t: torch.Tensor) -> torch.Tensor:
        return (t if idx is None else t[idx]).to(f32)

    # world -> camera in torch so that autograd carries the gradient on to the pose and the means
    T_cw = invert_pose(pose).to(f32)
    pc = take(gaussians.means) @ T_cw[:3, :3].transpose(0, 1) + T_cw[:3, 3]
    ids = gaussians.object_ids if idx is None else gaussians.object_ids[idx]
    want_obj = "object_id" in outputs
    color, depth, sil, feat, obj_id, obj_w, vis_k, inf_k, pairs = _Rasterize.apply(
        pc,
        take(gaussians.log_radii),
        take(gaussians.opacity_logits),
        take(gaussians.colors),
        take(gaussians.features),
        ids.to(torch.int64).contiguous(),
        (camera, int(tile_size), want_obj),
    )
    out = RenderOutput()
    if "color" in outputs:
        out.color = color
    if "depth" in outputs:
        out.depth = depth
    if "silhouette" in outputs:
        out.silhouette = sil
    if "feature" in outputs:
        out.feature = feat
    if want_obj:
        out.object_id, out.object_weight = obj_id, obj_w
    if idx is None:
        out.visible, out.in_frustum = vis_k, inf_k
    else:
        out.visible = torch.zeros(n_all, dtype=torch.bool)
        out.in_frustum = torch.zeros(n_all, dtype=torch.bool)
        out.visible[idx] = vis_k
        out.in_frustum[idx] = inf_k
    out.blended_pairs = int(pairs)
    return out


class CpuRenderer(BackendRenderer):
    """The plugin's product: :func:`render` with the configured tile size and threads."""

    def __init__(self, cfg: CpuRendererConfig) -> None:
        super().__init__("cpu", render, cfg)
        try:  # load numba now, so that a broken install fails before anything renders
            _numba()
        except (ImportError, OSError) as exc:  # OSError: llvmlite's library does not load
            raise PluginUnavailableError(
                f"renderer plugin 'cpu' is not available here: cannot load numba: "
                f"{type(exc).__name__}: {exc}"
            ) from exc

    @property
    def threads(self) -> int:
        """Threads the kernels run on."""
        return _set_threads(self.cfg.threads)


PLUGIN_SPECS = [
    PluginSpec(
        "cpu",
        "renderer",
        CpuRendererConfig,
        CpuRenderer,
        "fast multithreaded CPU renderer (numba kernels, analytic backward)",
        available=available,
    )
]
