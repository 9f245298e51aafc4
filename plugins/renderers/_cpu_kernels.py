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


@njit(cache=True)
def _tile_order(n_tiles, nt):
    """Tiles interleaved by thread: prange hands each thread one contiguous block of iterations,
    so block r gets tiles r, r + n, r + 2n, ... and a busy image region is shared by all."""
    perm = np.empty(n_tiles, np.int64)
    k = 0
    for r in range(nt):
        for t in range(r, n_tiles, nt):
            perm[k] = t
            k += 1
    return perm


@njit(cache=True)
def bin_gaussians(rect, width, height, ts):
    """Per-tile lists from the pixel boxes rect [M,4] (x0, x1, y0, y1 inclusive, x0 > x1: none).

    Returns offsets [n_tiles+1] int64 (tile t's list is lists[offsets[t]:offsets[t+1]], in
    increasing Gaussian index = depth order), lists [pairs] int32, gstart [M+1] int64 and gpair
    [pairs] int64 (the list slots of Gaussian g are gpair[gstart[g]:gstart[g+1]]).
    """
    m = rect.shape[0]
    ntx = (width + ts - 1) // ts
    nty = (height + ts - 1) // ts
    counts = np.zeros(ntx * nty, np.int64)
    gstart = np.zeros(m + 1, np.int64)
    for g in range(m):
        k = 0
        if rect[g, 0] <= rect[g, 1] and rect[g, 2] <= rect[g, 3]:
            for ty in range(rect[g, 2] // ts, rect[g, 3] // ts + 1):
                for tx in range(rect[g, 0] // ts, rect[g, 1] // ts + 1):
                    counts[ty * ntx + tx] += 1
                    k += 1
        gstart[g + 1] = gstart[g] + k
    offsets = np.zeros(ntx * nty + 1, np.int64)
    for t in range(ntx * nty):
        offsets[t + 1] = offsets[t] + counts[t]
    total = offsets[-1]
    lists = np.empty(total, np.int32)
    gpair = np.empty(total, np.int64)
    fill = offsets[:-1].copy()
    for g in range(m):
        if rect[g, 0] > rect[g, 1] or rect[g, 2] > rect[g, 3]:
            continue
        k = gstart[g]
        for ty in range(rect[g, 2] // ts, rect[g, 3] // ts + 1):
            for tx in range(rect[g, 0] // ts, rect[g, 1] // ts + 1):
                t = ty * ntx + tx
                lists[fill[t]] = g
                gpair[k] = fill[t]
                fill[t] += 1
                k += 1
    return offsets, lists, gstart, gpair


@njit(cache=True, inline="always")
def _falloff(g, lo, hi, centre, a, o, out_e, out_d):
    """out_e[k] = o * exp(-a d_k²), out_d[k] = d_k for pixel centres d_k = lo + k + 0.5 - centre.

    Three exps per run instead of one per pixel: exp(-a d_{k+1}²) = exp(-a d_k²) r_k with
    r_k = exp(-a (2 d_k + 1)) and r_{k+1} = r_k exp(-2a). Inside a cut-off box a d² <= ln 255
    (and a <= 23 once the run is longer than one pixel), so nothing overflows.
    """
    c = float(centre[g])
    aa = float(a[g])
    d = lo + 0.5 - c
    e = o * math.exp(-aa * d * d)
    n = hi - lo + 1
    out_d[0] = d
    out_e[0] = e
    if n > 1:
        r = math.exp(-aa * (2.0 * d + 1.0))
        q = math.exp(-2.0 * aa)
        for k in range(1, n):
            e *= r
            r *= q
            out_d[k] = d + k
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
    ntx = (width + ts - 1) // ts
    X0 = (t % ntx) * ts
    Y0 = (t // ntx) * ts
    tw = min(ts, width - X0)
    th = min(ts, height - Y0)
    npix = tw * th
    T = np.ones(npix)
    acc = np.zeros((npix, NCH))
    lst = np.zeros(npix, np.int32)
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
    accid = np.zeros((npix, max(n_ids, 1)), np.float32)
    ex = np.empty(ts)
    ey = np.empty(ts)
    dx = np.empty(ts)
    dy = np.empty(ts)
    n_done = 0
    pairs = 0
    for j in range(n_list):
        g = lists[start + j]
        x0 = max(rect[g, 0], X0)
        x1 = min(rect[g, 1], X0 + tw - 1)
        y0 = max(rect[g, 2], Y0)
        y1 = min(rect[g, 3], Y0 + th - 1)
        o = float(opac[g])
        _falloff(g, x0, x1, px, ax, o, ex, dx)
        _falloff(g, y0, y1, py, ay, 1.0, ey, dy)
        c0, c1, c2, c3 = (
            float(chans[g, 0]),
            float(chans[g, 1]),
            float(chans[g, 2]),
            float(chans[g, 3]),
        )
        c4, c5, c6, c7 = (
            float(chans[g, 4]),
            float(chans[g, 5]),
            float(chans[g, 6]),
            float(chans[g, 7]),
        )
        li = lid[j] if want_obj else 0
        hit = False
        for y in range(y0, y1 + 1):
            eyv = ey[y - y0]
            row = (y - Y0) * tw - X0
            for x in range(x0, x1 + 1):
                p = row + x
                tp = T[p]
                if tp < T_MIN:  # this pixel has stopped
                    continue
                a = ex[x - x0] * eyv
                if a < ALPHA_MIN:
                    continue
                if a > ALPHA_MAX:
                    a = ALPHA_MAX
                w = a * tp
                acc[p, 0] += w * c0
                acc[p, 1] += w * c1
                acc[p, 2] += w * c2
                acc[p, 3] += w * c3
                acc[p, 4] += w * c4
                acc[p, 5] += w * c5
                acc[p, 6] += w * c6
                acc[p, 7] += w * c7
                if want_obj:
                    accid[p, li] += w
                tp *= 1.0 - a
                T[p] = tp
                lst[p] = j + 1
                pairs += 1
                hit = True
                if tp < T_MIN:
                    n_done += 1
        if hit:
            visible[g] = 1
        if n_done == npix:
            break
    for p in range(npix):
        y = Y0 + p // tw
        x = X0 + p % tw
        color[y, x, 0] = acc[p, 0]
        color[y, x, 1] = acc[p, 1]
        color[y, x, 2] = acc[p, 2]
        depth[y, x] = acc[p, 3]
        sil[y, x] = acc[p, 4]
        feat[y, x, 0] = acc[p, 5]
        feat[y, x, 1] = acc[p, 6]
        feat[y, x, 2] = acc[p, 7]
        t_final[y, x] = T[p]
        last[y, x] = lst[p]
        if want_obj and lst[p] > 0:
            best = 0
            for k in range(1, n_ids):  # largest weight, the smallest id on ties
                wk, wb = accid[p, k], accid[p, best]
                if wk > wb or (wk == wb and uid[k] < uid[best]):
                    best = k
            obj_id[y, x] = id_of_cid[uid[best]]
            obj_w[y, x] = accid[p, best]
    return pairs


@njit(cache=True, parallel=True)
def forward(
    px, py, ax, ay, opac, chans, ids, want_obj, rect, offsets, lists, width, height, ts, n_threads
):
    """Blend every tile. Returns color [H,W,3], depth, silhouette [H,W], feature [H,W,3], t_final [H,W], last [H,W] (number of list entries up to
    the pixel's last contributor), obj_id [H,W], obj_w [H,W], visible [M] uint8, blended pairs."""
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
    pairs = np.zeros(n_tiles, np.int64)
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
    perm = _tile_order(n_tiles, n_threads)
    for k in prange(n_tiles):
        t = perm[k]
        pairs[t] = _forward_tile(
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
    return color, depth, sil, feat, t_final, last, obj_id, obj_w, visible, pairs.sum()


@njit(cache=True)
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
    grad_pair,
):
    ntx = (width + ts - 1) // ts
    X0 = (t % ntx) * ts
    Y0 = (t // ntx) * ts
    tw = min(ts, width - X0)
    th = min(ts, height - Y0)
    npix = tw * th
    T = np.empty(npix)
    lst = np.empty(npix, np.int32)
    G = np.empty((npix, NCH))
    B = np.zeros(npix)  # sum over later contributors of w * <dL/dimg, chans>
    jmax = 0
    for p in range(npix):
        y = Y0 + p // tw
        x = X0 + p % tw
        T[p] = t_final[y, x]
        lst[p] = last[y, x]
        jmax = max(jmax, lst[p])
        G[p, 0] = g_color[y, x, 0]
        G[p, 1] = g_color[y, x, 1]
        G[p, 2] = g_color[y, x, 2]
        G[p, 3] = g_depth[y, x]
        G[p, 4] = g_sil[y, x]
        G[p, 5] = g_feat[y, x, 0]
        G[p, 6] = g_feat[y, x, 1]
        G[p, 7] = g_feat[y, x, 2]
    ex = np.empty(ts)
    ey = np.empty(ts)
    dx = np.empty(ts)
    dy = np.empty(ts)
    start = offsets[t]
    for j in range(jmax - 1, -1, -1):
        g = lists[start + j]
        x0 = max(rect[g, 0], X0)
        x1 = min(rect[g, 1], X0 + tw - 1)
        y0 = max(rect[g, 2], Y0)
        y1 = min(rect[g, 3], Y0 + th - 1)
        o = float(opac[g])
        _falloff(g, x0, x1, px, ax, o, ex, dx)
        _falloff(g, y0, y1, py, ay, 1.0, ey, dy)
        aax = float(ax[g])
        aay = float(ay[g])
        c0, c1, c2, c3 = (
            float(chans[g, 0]),
            float(chans[g, 1]),
            float(chans[g, 2]),
            float(chans[g, 3]),
        )
        c4, c5, c6, c7 = (
            float(chans[g, 4]),
            float(chans[g, 5]),
            float(chans[g, 6]),
            float(chans[g, 7]),
        )
        gpx = gpy = gax = gay = gop = 0.0
        gc0 = gc1 = gc2 = gc3 = gc5 = gc6 = gc7 = 0.0
        for y in range(y0, y1 + 1):
            eyv = ey[y - y0]
            dyv = dy[y - y0]
            row = (y - Y0) * tw - X0
            for x in range(x0, x1 + 1):
                p = row + x
                if j >= lst[p]:
                    continue
                a = ex[x - x0] * eyv
                if a < ALPHA_MIN:
                    continue
                clamped = a > ALPHA_MAX
                if clamped:
                    a = ALPHA_MAX
                inv = 1.0 / (1.0 - a)
                ti = T[p] * inv
                w = a * ti
                g0, g1, g2, g3 = G[p, 0], G[p, 1], G[p, 2], G[p, 3]
                g4, g5, g6, g7 = G[p, 4], G[p, 5], G[p, 6], G[p, 7]
                gdotc = (
                    g0 * c0 + g1 * c1 + g2 * c2 + g3 * c3 + g4 * c4 + g5 * c5 + g6 * c6 + g7 * c7
                )
                dl_da = gdotc * ti - B[p] * inv
                B[p] += gdotc * w
                gc0 += w * g0
                gc1 += w * g1
                gc2 += w * g2
                gc3 += w * g3
                gc5 += w * g5
                gc6 += w * g6
                gc7 += w * g7
                T[p] = ti
                if not clamped:
                    ga = dl_da * a  # dL/d(-q), q = ax dx² + ay dy²
                    dxv = dx[x - x0]
                    gop += ga / o
                    gpx += ga * 2.0 * aax * dxv
                    gpy += ga * 2.0 * aay * dyv
                    gax -= ga * dxv * dxv
                    gay -= ga * dyv * dyv
        s = start + j
        grad_pair[s, 0] = gpx
        grad_pair[s, 1] = gpy
        grad_pair[s, 2] = gax
        grad_pair[s, 3] = gay
        grad_pair[s, 4] = gop
        grad_pair[s, 5] = gc0
        grad_pair[s, 6] = gc1
        grad_pair[s, 7] = gc2
        grad_pair[s, 8] = gc3
        grad_pair[s, 9] = 0.0  # the silhouette channel is the constant 1
        grad_pair[s, 10] = gc5
        grad_pair[s, 11] = gc6
        grad_pair[s, 12] = gc7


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
    gstart,
    gpair,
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
    """Gradients [M, 13]: d/d(px, py, ax, ay, opac) then d/d chans[8], given dL/d of the images."""
    n_tiles = offsets.shape[0] - 1
    m = px.shape[0]
    # slots a tile never reaches (behind every pixel's last contributor) stay zero
    grad_pair = np.zeros((lists.shape[0], NGRAD), np.float32)
    perm = _tile_order(n_tiles, n_threads)
    for k in prange(n_tiles):
        t = perm[k]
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
            grad_pair,
        )
    grads = np.zeros((m, NGRAD), np.float32)
    for g in prange(m):
        for k in range(gstart[g], gstart[g + 1]):
            s = gpair[k]
            for c in range(NGRAD):
                grads[g, c] += grad_pair[s, c]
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
