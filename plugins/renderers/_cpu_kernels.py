"""Numba kernels of the ``cpu`` renderer: tile binning, forward blend, analytic backward.

Imported only when the ``cpu`` renderer runs (numba is an optional extra). All kernels take the
Gaussians already culled and sorted front to back, as 2D parameters:

    px, py [M] float32  projected centre, pixels
    ax, ay [M] float32  1/(2 s_x²), 1/(2 s_y²): the falloff is exp(-(ax du² + ay dv²))
    opac   [M] float32  opacity in (0, 1)
    chans  [M,8] float32 the blended channels: r, g, b, depth z, 1 (silhouette), f0, f1, f2

Arithmetic is float64 inside (storage float32), and the backward re-evaluates alpha with exactly
the forward's operations, so "did Gaussian j contribute at pixel p" is decided identically.
The falloff is separable (isotropic Gaussians are axis-aligned in the image), so per Gaussian
and tile it costs one exp per column and per row of its box, not one per pixel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

NEAR = 0.01
ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_MIN = 1e-4
NCH = 8
NGRAD = 5 + NCH  # d/d(px, py, ax, ay, opac) and d/d chans
LANES = 16  # pixels of a tile row handled as one vector (a compile-time size)


def _f32_at_least(c: float) -> np.float32:
    """The smallest float32 >= c: for a float32 x, x >= c exactly when x >= this."""
    f = np.float32(c)
    return f if float(f) >= c else np.nextafter(f, np.float32(np.inf))


# float32 constants, so that the pixel loops stay float32 (a float64 literal would promote them)
_AMIN = _f32_at_least(ALPHA_MIN)
_AMAX = np.float32(ALPHA_MAX)
_TMIN = _f32_at_least(T_MIN)
_ONE = np.float32(1.0)
_ZERO = np.float32(0.0)
# the backward's per-Gaussian sums over pixels may be reordered (vectorised); no decision depends
# on them. The forward's pixel loop has no float reduction and needs no fastmath.
_FM_BWD = {"nsz", "reassoc", "contract", "arcp"}


@njit(cache=True)
def bin_gaussians(rect, width, height, ts):
    """Per-tile lists from the pixel boxes rect [M,4] (x0, x1, y0, y1 inclusive, x0 > x1: none).

    Returns offsets [n_tiles+1] int64 (tile t's list is lists[offsets[t]:offsets[t+1]], in
    increasing Gaussian index = depth order) and lists [pairs] int32.
    """
    m = rect.shape[0]
    ntx = (width + ts - 1) // ts
    nty = (height + ts - 1) // ts
    counts = np.zeros(ntx * nty + 1, np.int64)
    for g in range(m):
        if rect[g, 0] <= rect[g, 1] and rect[g, 2] <= rect[g, 3]:
            for ty in range(rect[g, 2] // ts, rect[g, 3] // ts + 1):
                for tx in range(rect[g, 0] // ts, rect[g, 1] // ts + 1):
                    counts[ty * ntx + tx + 1] += 1
    offsets = np.cumsum(counts)
    lists = np.empty(offsets[-1], np.int32)
    fill = offsets[:-1].copy()
    for g in range(m):
        if rect[g, 0] > rect[g, 1] or rect[g, 2] > rect[g, 3]:
            continue
        for ty in range(rect[g, 2] // ts, rect[g, 3] // ts + 1):
            for tx in range(rect[g, 0] // ts, rect[g, 1] // ts + 1):
                t = ty * ntx + tx
                lists[fill[t]] = g
                fill[t] += 1
    return offsets, lists


@njit(cache=True)
def _tile_falloff(lo, hi, origin, n, centre, a, o, out_e, out_d):
    """Over n pixel columns (or rows) origin + k: out_e[k] = o exp(-a d_k²) inside [lo, hi] and 0
    outside, out_d[k] = d_k = origin + k + 0.5 - centre (float32 out).

    float64 recurrence, three exps per run instead of one per pixel: exp(-a d_{k+1}²) =
    exp(-a d_k²) r_k with r_k = exp(-a (2 d_k + 1)), r_{k+1} = r_k exp(-2a). Inside a cut-off
    box a d² <= ln 255 (and a <= 23 once the run is longer than one pixel): nothing overflows.
    Not fastmath: forward and backward must get bit-identical alphas.
    """
    for k in range(n):
        out_e[k] = 0.0
        out_d[k] = origin + k + 0.5 - centre
    d = lo + 0.5 - centre
    e = o * math.exp(-a * d * d)
    out_e[lo - origin] = e
    if hi > lo:
        r = math.exp(-a * (2.0 * d + 1.0))
        q = math.exp(-2.0 * a)
        for k in range(lo - origin + 1, hi - origin + 1):
            e *= r
            r *= q
            out_e[k] = e


@njit(cache=True)
def _forward_tile(
    t,
    px,
    py,
    ax,
    ay,
    opac,
    chans,
    cid,
    n_cid,
    id_of_cid,
    want_obj,
    rect,
    offsets,
    lists,
    width,
    height,
    ts,
    color,
    depth,
    sil,
    feat,
    t_final,
    last,
    obj_id,
    obj_w,
    visible,
):
    """Blend tile t.

    The pixel loops vectorise: per-pixel state lives in chunks of LANES pixels of a tile row
    (S[row chunk, channel, lane], constant inner sizes, so the compiler sees independent
    accesses), every Gaussian runs branch-free over whole chunks with alpha set to 0 where the
    contract skips the pair, and lanes outside the image start with T = 0 (never blend).
    """
    ntx = (width + ts - 1) // ts
    X0 = (t % ntx) * ts
    Y0 = (t // ntx) * ts
    tw = min(ts, width - X0)
    th = min(ts, height - Y0)
    nchk = (ts + LANES - 1) // LANES
    S = np.zeros((th * nchk, NCH + 1, LANES), np.float32)  # channels 0..7: sums, 8: T
    lst = np.zeros((th * nchk, LANES), np.int32)
    for ly in range(th):
        for lx in range(tw):
            S[ly * nchk + lx // LANES, NCH, lx % LANES] = 1.0
    start = offsets[t]
    n_list = offsets[t + 1] - start
    # object ids of the tile's Gaussians -> local 0..n_ids-1 (in order of first appearance)
    n_ids = 0
    lid = np.zeros(n_list if want_obj else 1, np.int32)
    uid = np.zeros(n_list if want_obj else 1, np.int64)
    if want_obj:
        table = np.full(n_cid, -1, np.int32)
        for j in range(n_list):
            k = cid[lists[start + j]]
            if table[k] < 0:
                table[k] = n_ids
                uid[n_ids] = k
                n_ids += 1
            lid[j] = table[k]
    accid = np.zeros((max(n_ids, 1), th * nchk, LANES), np.float32)
    ex = np.empty(nchk * LANES, np.float32)
    dx = np.empty(nchk * LANES, np.float32)
    ey = np.empty(th, np.float32)
    dy = np.empty(th, np.float32)
    n_live = tw * th
    pairs = 0
    for j in range(n_list):
        g = lists[start + j]
        x0 = max(rect[g, 0], X0)
        x1 = min(rect[g, 1], X0 + tw - 1)
        y0 = max(rect[g, 2], Y0)
        y1 = min(rect[g, 3], Y0 + th - 1)
        _tile_falloff(x0, x1, X0, nchk * LANES, float(px[g]), float(ax[g]), float(opac[g]), ex, dx)
        _tile_falloff(y0, y1, Y0, th, float(py[g]), float(ay[g]), 1.0, ey, dy)
        c0, c1, c2, c3 = chans[g, 0], chans[g, 1], chans[g, 2], chans[g, 3]
        c4, c5, c6, c7 = chans[g, 4], chans[g, 5], chans[g, 6], chans[g, 7]
        li = lid[j] if want_obj else 0
        jj = np.int32(j + 1)
        cnt = 0
        done = 0
        for ly in range(y0 - Y0, y1 - Y0 + 1):
            eyv = ey[ly]
            for k in range((x0 - X0) // LANES, (x1 - X0) // LANES + 1):
                r = ly * nchk + k
                for lx in range(LANES):
                    tp = S[r, NCH, lx]
                    a = ex[k * LANES + lx] * eyv
                    ok = (a >= _AMIN) & (tp >= _TMIN)
                    a = min(a, _AMAX) if ok else _ZERO
                    w = a * tp
                    S[r, 0, lx] += w * c0
                    S[r, 1, lx] += w * c1
                    S[r, 2, lx] += w * c2
                    S[r, 3, lx] += w * c3
                    S[r, 4, lx] += w * c4
                    S[r, 5, lx] += w * c5
                    S[r, 6, lx] += w * c6
                    S[r, 7, lx] += w * c7
                    accid[li, r, lx] += w
                    tn = tp * (_ONE - a)
                    S[r, NCH, lx] = tn
                    lst[r, lx] = jj if ok else lst[r, lx]
                    cnt += 1 if ok else 0
                    done += 1 if ok & (tn < _TMIN) else 0
        if cnt > 0:
            visible[g] = 1
        pairs += cnt
        n_live -= done
        if n_live == 0:
            break
    for ly in range(th):
        for lx in range(tw):
            r = ly * nchk + lx // LANES
            q = lx % LANES
            y = Y0 + ly
            x = X0 + lx
            color[y, x, 0] = S[r, 0, q]
            color[y, x, 1] = S[r, 1, q]
            color[y, x, 2] = S[r, 2, q]
            depth[y, x] = S[r, 3, q]
            sil[y, x] = S[r, 4, q]
            feat[y, x, 0] = S[r, 5, q]
            feat[y, x, 1] = S[r, 6, q]
            feat[y, x, 2] = S[r, 7, q]
            t_final[y, x] = S[r, NCH, q]
            last[y, x] = lst[r, q]
            if want_obj and lst[r, q] > 0:
                best = 0
                for k in range(1, n_ids):  # largest weight, the smallest id on ties
                    wk, wb = accid[k, r, q], accid[best, r, q]
                    if wk > wb or (wk == wb and uid[k] < uid[best]):
                        best = k
                obj_id[y, x] = id_of_cid[uid[best]]
                obj_w[y, x] = accid[best, r, q]
    return pairs


@njit(cache=True, parallel=True)
def forward(
    px, py, ax, ay, opac, chans, ids, want_obj, rect, offsets, lists, width, height, ts, n_threads
):
    """Blend every tile. Returns color [H,W,3], depth, silhouette [H,W], feature [H,W,3],
    t_final [H,W], last [H,W] (number of list entries up to the pixel's last contributor),
    obj_id [H,W], obj_w [H,W], visible [M] uint8, blended pairs."""
    n_tiles = offsets.shape[0] - 1
    m = px.shape[0]
    color = np.zeros((height, width, 3), np.float32)
    depth = np.zeros((height, width), np.float32)
    sil = np.zeros((height, width), np.float32)
    feat = np.zeros((height, width, 3), np.float32)
    t_final = np.ones((height, width), np.float32)
    last = np.zeros((height, width), np.int32)
    obj_id = np.full((height, width), -1, np.int64)
    obj_w = np.zeros((height, width), np.float32)
    visible = np.zeros(m, np.uint8)
    # object ids made compact (0..n_cid-1) so that a tile can map them with a small table
    if want_obj and m > 0 and ids.min() >= 0 and ids.max() < 65536:
        cid = ids
        id_of_cid = np.arange(ids.max() + 1)
    elif want_obj and m > 0:
        id_of_cid = np.unique(ids)
        cid = np.searchsorted(id_of_cid, ids)
    else:
        cid = np.zeros(max(m, 1), np.int64)
        id_of_cid = np.zeros(1, np.int64)
    n_cid = id_of_cid.shape[0]
    nt = max(1, min(n_threads, n_tiles))
    pairs = np.zeros(nt, np.int64)
    # worker r takes tiles r, r + nt, ...: a busy image region is shared by all workers
    for r in prange(nt):
        s = 0
        for t in range(r, n_tiles, nt):
            s += _forward_tile(
                t,
                px,
                py,
                ax,
                ay,
                opac,
                chans,
                cid,
                n_cid,
                id_of_cid,
                want_obj,
                rect,
                offsets,
                lists,
                width,
                height,
                ts,
                color,
                depth,
                sil,
                feat,
                t_final,
                last,
                obj_id,
                obj_w,
                visible,
            )
        pairs[r] = s
    return color, depth, sil, feat, t_final, last, obj_id, obj_w, visible, pairs.sum()


@njit(cache=True, fastmath=_FM_BWD, error_model="numpy")
def _backward_tile(
    t,
    px,
    py,
    ax,
    ay,
    opac,
    chans,
    rect,
    offsets,
    lists,
    width,
    height,
    ts,
    g_color,
    g_depth,
    g_sil,
    g_feat,
    t_final,
    last,
    grads,
):
    """Back to front over tile t (layout as in the forward), adding each Gaussian's gradient sums
    to grads [M, 13]. T is recovered by division; S channels 0..7: dL/d image, 8: T, 9: the sum
    over later contributors of w <dL/d image, chans>."""
    ntx = (width + ts - 1) // ts
    X0 = (t % ntx) * ts
    Y0 = (t // ntx) * ts
    tw = min(ts, width - X0)
    th = min(ts, height - Y0)
    nchk = (ts + LANES - 1) // LANES
    S = np.zeros((th * nchk, NCH + 2, LANES), np.float32)
    lst = np.zeros((th * nchk, LANES), np.int32)
    jmax = 0
    for ly in range(th):
        for lx in range(tw):
            r = ly * nchk + lx // LANES
            q = lx % LANES
            y = Y0 + ly
            x = X0 + lx
            S[r, 0, q] = g_color[y, x, 0]
            S[r, 1, q] = g_color[y, x, 1]
            S[r, 2, q] = g_color[y, x, 2]
            S[r, 3, q] = g_depth[y, x]
            S[r, 4, q] = g_sil[y, x]
            S[r, 5, q] = g_feat[y, x, 0]
            S[r, 6, q] = g_feat[y, x, 1]
            S[r, 7, q] = g_feat[y, x, 2]
            S[r, NCH, q] = t_final[y, x]
            lst[r, q] = last[y, x]
            jmax = max(jmax, last[y, x])
    ex = np.empty(nchk * LANES, np.float32)
    dx = np.empty(nchk * LANES, np.float32)
    ey = np.empty(th, np.float32)
    dy = np.empty(th, np.float32)
    start = offsets[t]
    for j in range(jmax - 1, -1, -1):
        g = lists[start + j]
        x0 = max(rect[g, 0], X0)
        x1 = min(rect[g, 1], X0 + tw - 1)
        y0 = max(rect[g, 2], Y0)
        y1 = min(rect[g, 3], Y0 + th - 1)
        o = float(opac[g])
        _tile_falloff(x0, x1, X0, nchk * LANES, float(px[g]), float(ax[g]), o, ex, dx)
        _tile_falloff(y0, y1, Y0, th, float(py[g]), float(ay[g]), 1.0, ey, dy)
        c0, c1, c2, c3 = chans[g, 0], chans[g, 1], chans[g, 2], chans[g, 3]
        c4, c5, c6, c7 = chans[g, 4], chans[g, 5], chans[g, 6], chans[g, 7]
        s_ga = s_gax = s_gaxx = s_gay = s_gayy = _ZERO
        gc0 = gc1 = gc2 = gc3 = gc5 = gc6 = gc7 = _ZERO
        for ly in range(y0 - Y0, y1 - Y0 + 1):
            eyv = ey[ly]
            dyv = dy[ly]
            r_ga = r_gax = r_gaxx = _ZERO
            for k in range((x0 - X0) // LANES, (x1 - X0) // LANES + 1):
                r = ly * nchk + k
                for lx in range(LANES):
                    a = ex[k * LANES + lx] * eyv
                    ok = (j < lst[r, lx]) & (a >= _AMIN)
                    free = ok & (a <= _AMAX)  # not clamped: alpha depends on the parameters
                    a = min(a, _AMAX) if ok else _ZERO
                    inv = _ONE / (_ONE - a)
                    ti = S[r, NCH, lx] * inv
                    w = a * ti
                    h0, h1, h2, h3 = S[r, 0, lx], S[r, 1, lx], S[r, 2, lx], S[r, 3, lx]
                    h4, h5, h6, h7 = S[r, 4, lx], S[r, 5, lx], S[r, 6, lx], S[r, 7, lx]
                    gdotc = (
                        h0 * c0
                        + h1 * c1
                        + h2 * c2
                        + h3 * c3
                        + h4 * c4
                        + h5 * c5
                        + h6 * c6
                        + h7 * c7
                    )
                    bp = S[r, NCH + 1, lx]
                    ga = (gdotc * ti - bp * inv) * a if free else _ZERO  # dL/d(-q)
                    S[r, NCH + 1, lx] = bp + gdotc * w
                    S[r, NCH, lx] = ti
                    gc0 += w * h0
                    gc1 += w * h1
                    gc2 += w * h2
                    gc3 += w * h3
                    gc5 += w * h5
                    gc6 += w * h6
                    gc7 += w * h7
                    dxv = dx[k * LANES + lx]
                    r_ga += ga
                    r_gax += ga * dxv
                    r_gaxx += ga * dxv * dxv
            s_ga += r_ga
            s_gax += r_gax
            s_gaxx += r_gaxx
            s_gay += r_ga * dyv
            s_gayy += r_ga * dyv * dyv
        aax = float(ax[g])
        aay = float(ay[g])
        grads[g, 0] += 2.0 * aax * s_gax
        grads[g, 1] += 2.0 * aay * s_gay
        grads[g, 2] -= s_gaxx
        grads[g, 3] -= s_gayy
        grads[g, 4] += s_ga / o
        grads[g, 5] += gc0
        grads[g, 6] += gc1
        grads[g, 7] += gc2
        grads[g, 8] += gc3
        # grads[g, 9]: the silhouette channel is the constant 1
        grads[g, 10] += gc5
        grads[g, 11] += gc6
        grads[g, 12] += gc7


@njit(cache=True, parallel=True)
def backward(
    px,
    py,
    ax,
    ay,
    opac,
    chans,
    rect,
    offsets,
    lists,
    width,
    height,
    ts,
    g_color,
    g_depth,
    g_sil,
    g_feat,
    t_final,
    last,
    n_threads,
):
    """Gradients [M, 13]: d/d(px, py, ax, ay, opac) then d/d chans[8], given dL/d of the images.

    Worker r owns tiles r, r + nt, ... and its own [M, 13] sums, added in a fixed order at the
    end: no atomics, and the same result on every run with the same thread count."""
    n_tiles = offsets.shape[0] - 1
    m = px.shape[0]
    nt = max(1, min(n_threads, n_tiles))
    part = np.zeros((nt, m, NGRAD), np.float32)
    for r in prange(nt):
        for t in range(r, n_tiles, nt):
            _backward_tile(
                t,
                px,
                py,
                ax,
                ay,
                opac,
                chans,
                rect,
                offsets,
                lists,
                width,
                height,
                ts,
                g_color,
                g_depth,
                g_sil,
                g_feat,
                t_final,
                last,
                part[r],
            )
    grads = part[0].copy()
    for r in range(1, nt):
        grads += part[r]
    return grads


@njit(cache=True, parallel=True)
def project(pc, log_r, logit, fx, fy, cx, cy, width, height):
    """Camera-space Gaussians -> 2D parameters, frustum flags and cut-off boxes.

    pc [K,3], log_r [K], logit [K] float32. Returns px, py, ax, ay, opac [K] float32, rect [K,4]
    int32 (see bin_gaussians; empty where culled: behind the near plane, opacity below 1/255, or the
    box misses the image), in_frustum [K] uint8.
    """
    k_all = pc.shape[0]
    px = np.zeros(k_all, np.float32)
    py = np.zeros(k_all, np.float32)
    ax = np.ones(k_all, np.float32)
    ay = np.ones(k_all, np.float32)
    opac = np.zeros(k_all, np.float32)
    rect = np.empty((k_all, 4), np.int32)
    in_frustum = np.zeros(k_all, np.uint8)
    for i in prange(k_all):
        rect[i, 0], rect[i, 1], rect[i, 2], rect[i, 3] = 1, 0, 1, 0
        z = float(pc[i, 2])
        if not z > NEAR:  # also rejects NaN
            continue
        inv_z = 1.0 / z
        u = fx * float(pc[i, 0]) * inv_z + cx
        v = fy * float(pc[i, 1]) * inv_z + cy
        if 0.0 <= u < width and 0.0 <= v < height:
            in_frustum[i] = 1
        k = z * math.exp(-float(log_r[i]))
        o = 1.0 / (1.0 + math.exp(-float(logit[i])))
        px[i] = u
        py[i] = v
        ax[i] = 0.5 * k * k / (fx * fx)
        ay[i] = 0.5 * k * k / (fy * fy)
        opac[i] = o
        o32 = float(opac[i])  # the box must be that of the float32 values the kernels use
        if o32 < ALPHA_MIN:
            continue
        ext = math.sqrt(2.0 * math.log(o32 / ALPHA_MIN)) * (1.0 + 1e-4) + 1e-4
        hx = ext / math.sqrt(2.0 * float(ax[i]))
        hy = ext / math.sqrt(2.0 * float(ay[i]))
        fx0 = max(math.ceil(float(px[i]) - hx - 0.5), 0.0)
        fx1 = min(math.floor(float(px[i]) + hx - 0.5), width - 1.0)
        fy0 = max(math.ceil(float(py[i]) - hy - 0.5), 0.0)
        fy1 = min(math.floor(float(py[i]) + hy - 0.5), height - 1.0)
        if fx0 > fx1 or fy0 > fy1:
            continue
        rect[i, 0], rect[i, 1], rect[i, 2], rect[i, 3] = int(fx0), int(fx1), int(fy0), int(fy1)
    return px, py, ax, ay, opac, rect, in_frustum


@njit(cache=True, parallel=True)
def gather(order, pc, px, py, ax, ay, opac, rect, colors, features, ids):
    """The survivors in depth order: 2D parameters [M], rect [M,4], chans [M,8], ids [M]."""
    m = order.shape[0]
    gpx = np.empty(m, np.float32)
    gpy = np.empty(m, np.float32)
    gax = np.empty(m, np.float32)
    gay = np.empty(m, np.float32)
    gop = np.empty(m, np.float32)
    grect = np.empty((m, 4), np.int32)
    chans = np.empty((m, NCH), np.float32)
    gids = np.empty(m, np.int64)
    for j in prange(m):
        i = order[j]
        gpx[j], gpy[j], gax[j], gay[j], gop[j] = px[i], py[i], ax[i], ay[i], opac[i]
        for c in range(4):
            grect[j, c] = rect[i, c]
        chans[j, 0], chans[j, 1], chans[j, 2] = colors[i, 0], colors[i, 1], colors[i, 2]
        chans[j, 3] = pc[i, 2]
        chans[j, 4] = 1.0
        chans[j, 5], chans[j, 6], chans[j, 7] = features[i, 0], features[i, 1], features[i, 2]
        gids[j] = ids[i]
    return gpx, gpy, gax, gay, gop, grect, chans, gids


@njit(cache=True, parallel=True)
def chain(order, grads, pc, log_r, logit, fx, fy, k_all):
    """Gradients of the 2D parameters [M,13] -> of pc [K,3], log_r, logit [K], colors, features
    [K,3], through the projection, s = r f / z and the sigmoid (rows not in ``order`` stay 0)."""
    d_pc = np.zeros((k_all, 3), np.float32)
    d_logr = np.zeros(k_all, np.float32)
    d_logit = np.zeros(k_all, np.float32)
    d_col = np.zeros((k_all, 3), np.float32)
    d_feat = np.zeros((k_all, 3), np.float32)
    for j in prange(order.shape[0]):
        i = order[j]
        x, y, z = float(pc[i, 0]), float(pc[i, 1]), float(pc[i, 2])
        inv_z = 1.0 / z
        k = z * math.exp(-float(log_r[i]))
        a_x = 0.5 * k * k / (fx * fx)
        a_y = 0.5 * k * k / (fy * fy)
        o = 1.0 / (1.0 + math.exp(-float(logit[i])))
        gpx, gpy = float(grads[j, 0]), float(grads[j, 1])
        gs = float(grads[j, 2]) * a_x + float(grads[j, 3]) * a_y  # d/d(log a) summed
        d_pc[i, 0] = gpx * fx * inv_z
        d_pc[i, 1] = gpy * fy * inv_z
        # px = fx x / z: d/dz = -fx x / z²; a ∝ z²: d a / dz = 2 a / z; depth channel = z
        d_pc[i, 2] = (-(gpx * fx * x + gpy * fy * y) * inv_z + 2.0 * gs) * inv_z + grads[j, 8]
        d_logr[i] = -2.0 * gs  # a ∝ exp(-2 log r)
        d_logit[i] = grads[j, 4] * o * (1.0 - o)
        d_col[i, 0], d_col[i, 1], d_col[i, 2] = grads[j, 5], grads[j, 6], grads[j, 7]
        d_feat[i, 0], d_feat[i, 1], d_feat[i, 2] = grads[j, 10], grads[j, 11], grads[j, 12]
    return d_pc, d_logr, d_logit, d_col, d_feat
