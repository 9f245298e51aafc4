"""Mean SSIM of an image against a fixed target and its gradient, as numba loops (CPU).

The same quantity as ``gsg_core.mapping.losses.fast_ssim`` (11x11 Gaussian window applied as a row pass
and a column pass, zero padding, 'same' size), computed in one call that also returns dSSIM/dx,
so the mapping loss's backward is a multiplication. torch's grouped 1-D convolutions took
~14 ms per SSIM and backward at 320x240x3 on 2 cores (two per optimisation step); these loops
take ~4 ms.

Images are [H,W,C] (or [H,W]) C-contiguous, float32 or float64 (arithmetic in that type, the
mean summed in float64). Each is handled as H rows of W*C values, so a shift by one pixel is a
shift by C values and no channel-first copy is needed.
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def _window(src, g, step, tmp, out):  # pragma: no cover - numba
    """out = column pass of (row pass of src) with the symmetric window g [k]; src, tmp, out
    [n,H,W*C] with pixels ``step`` = C values apart.

    The inner loops index views from 0 (``ov[i] += gj * sv[i]``): an index like ``x + off``
    with a negative ``off`` keeps numba's negative-index wraparound check in the loop, which
    stops it from vectorising (5x slower)."""
    n, h, wc = src.shape
    k = g.shape[0]
    pad = k // 2
    for r in prange(n * h):
        c = r // h
        y = r % h
        o = tmp[c, y]
        s = src[c, y]
        o[:] = 0.0
        for j in range(k):
            gj = g[j]
            off = (j - pad) * step
            lo = max(0, -off)
            hi = min(wc, wc - off)
            ov = o[lo:hi]
            sv = s[lo + off : hi + off]
            for i in range(hi - lo):
                ov[i] += gj * sv[i]
    for r in prange(n * h):
        c = r // h
        y = r % h
        o = out[c, y]
        o[:] = 0.0
        for j in range(k):
            yy = y + j - pad
            if 0 <= yy < h:
                gj = g[j]
                s = tmp[c, yy]
                for i in range(wc):
                    o[i] += gj * s[i]


@njit(cache=True, parallel=True)
def _statistics_inputs(x, y, p):  # pragma: no cover - numba
    """p [5,H,WC] <- x, y, x², y², xy (x, y [H,WC])."""
    h, wc = x.shape
    for j in prange(h):
        for q in range(wc):
            a = x[j, q]
            b = y[j, q]
            p[0, j, q] = a
            p[1, j, q] = b
            p[2, j, q] = a * a
            p[3, j, q] = b * b
            p[4, j, q] = a * b


@njit(cache=True, parallel=True, error_model="numpy")  # x / 0 -> inf, as torch
def _ssim_and_adjoints(st, c1, c2, d, row_sums):  # pragma: no cover - numba
    """From the window statistics st [5,H,WC] (mu_x, mu_y, E x², E y², E xy): the SSIM map's
    per-row sums (row_sums [H], float64) and d [3,H,WC] = dS/d(mu_x, E x², E xy) per value."""
    h, wc = st.shape[1], st.shape[2]
    for j in prange(h):
        acc = 0.0
        for q in range(wc):
            mx = st[0, j, q]
            my = st[1, j, q]
            a1 = 2 * mx * my + c1
            a2 = 2 * (st[4, j, q] - mx * my) + c2
            b1 = mx * mx + my * my + c1
            b2 = (st[2, j, q] - mx * mx) + (st[3, j, q] - my * my) + c2
            s = (a1 * a2) / (b1 * b2)
            acc += s
            d[0, j, q] = s * (2 * my / a1 - 2 * my / a2 - 2 * mx / b1 + 2 * mx / b2)
            d[1, j, q] = -s / b2
            d[2, j, q] = 2 * s / a2
        row_sums[j] = acc


@njit(cache=True, parallel=True)
def _combine(x, y, wd, scale, grad):  # pragma: no cover - numba
    """grad = scale (W d_mu + 2 x W d_exx + y W d_exy), the window (its own adjoint) applied."""
    h, wc = x.shape
    for j in prange(h):
        for q in range(wc):
            grad[j, q] = scale * (wd[0, j, q] + 2 * x[j, q] * wd[1, j, q] + y[j, q] * wd[2, j, q])


_scratch = threading.local()


def _workspace(h: int, wc: int, dtype: np.dtype) -> tuple[np.ndarray, ...]:
    """Scratch arrays reused between calls of one thread: fresh multi-MB arrays cost more in
    page faults (~7 ms a call) than the loops themselves."""
    key = (h, wc, np.dtype(dtype).str)
    if getattr(_scratch, "key", None) != key:
        big = np.empty((3, 5, h, wc), dtype)  # statistic inputs, row-pass result, statistics
        small = np.empty((2, 3, h, wc), dtype)  # adjoints, windowed adjoints
        _scratch.key, _scratch.arrays = key, (big[0], big[1], big[2], small[0], small[1])
    return _scratch.arrays


def ssim_with_grad(
    x: np.ndarray, y: np.ndarray, g: np.ndarray, c1: float, c2: float, want_grad: bool = True
) -> tuple[float, np.ndarray | None]:
    """Mean SSIM of x against y ([H,W,C] or [H,W], same float dtype, C-contiguous) with the
    window g [k], and dSSIM/dx shaped as x (a new array; None unless ``want_grad``)."""
    h, w = x.shape[:2]
    step = x.shape[2] if x.ndim == 3 else 1
    x2, y2 = x.reshape(h, w * step), y.reshape(h, w * step)
    g = np.asarray(g, dtype=x.dtype)
    p, tmp, st, d, wd = _workspace(h, w * step, x.dtype)
    _statistics_inputs(x2, y2, p)
    _window(p, g, step, tmp, st)
    row_sums = np.empty(h, np.float64)
    _ssim_and_adjoints(st, x.dtype.type(c1), x.dtype.type(c2), d, row_sums)
    mean = float(row_sums.sum()) / x.size
    if not want_grad:
        return mean, None
    _window(d, g, step, tmp[:3], wd)
    grad = np.empty_like(x2)
    _combine(x2, y2, wd, x.dtype.type(1.0 / x.size), grad)
    return mean, grad.reshape(x.shape)
