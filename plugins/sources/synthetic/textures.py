"""Procedural solid textures for the synthetic scenes.

Every texture is a function of the surface point in the primitive's own metric frame (so a texture
moves with its object) and of the local surface normal (so a book's cover and its page edges
differ). All functions are vectorised: points ``p`` are [N,3] float64, normals ``n`` [N,3], and the
result is an albedo [N,3] float64 in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_M32 = np.int64(0xFFFFFFFF)
MIN_FEATURE = 0.015
"""Smallest pattern period, metres: about 2 pixels at 2 m for 320x240, so that patterns do not
alias (aliasing is view-dependent noise that a multi-view reconstruction cannot reproduce)."""


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Integer lattice coordinates -> pseudo-random floats in [0, 1) (a 32-bit integer hash)."""
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791) ^ np.int64((seed * 2654435761) & _M32)
    h &= _M32
    h = ((h ^ (h >> 16)) * 0x45D9F3B) & _M32
    h = ((h ^ (h >> 16)) * 0x45D9F3B) & _M32
    h ^= h >> 16
    return (h & 0xFFFFFF).astype(np.float64) / float(0x1000000)


_TABLE_BITS = 6
_TABLE_N = 1 << _TABLE_BITS
_MASK = _TABLE_N - 1
_corner_table: np.ndarray | None = None


def _corners() -> np.ndarray:
    """[N^3, 8] float32: the lattice values at the 8 corners of every cell of a periodic table.

    Built once from a fixed seed (the textures' own seeds shift the lookup instead), so that noise
    is a single row gather per point.
    """
    global _corner_table
    if _corner_table is None:
        n = _TABLE_N
        vals = np.random.default_rng(20261213).random((n, n, n)).astype(np.float32)
        cols = []
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    cols.append(np.roll(vals, (-dx, -dy, -dz), axis=(0, 1, 2)).reshape(-1))
        _corner_table = np.stack(cols, 1)
    return _corner_table


def _seed_offset(seed: int) -> np.ndarray:
    return np.array(
        [(seed * 7919) % 1024, (seed * 104729) % 1024, (seed * 1299709) % 1024], dtype=np.float32
    )


def value_noise(p: np.ndarray, seed: int) -> np.ndarray:
    """Smooth lattice noise in [0, 1) at points [N,3] (trilinear with a smoothstep fade).

    The lattice repeats every 64 cells; each seed reads it at a different offset. Evaluated by a
    numba loop when numba is present (anti-aliased frames shade 9 points per pixel),
    with the same float32 operations as ``value_noise_numpy``.
    """
    if _noise_kernel is None:
        return value_noise_numpy(p, seed)
    out = np.empty(len(p), dtype=np.float64)
    _noise_kernel(np.ascontiguousarray(p, dtype=np.float64), _seed_offset(seed), _corners(), out)
    return out


def value_noise_numpy(p: np.ndarray, seed: int) -> np.ndarray:
    """``value_noise`` in plain numpy (the reference of the numba loop)."""
    table = _corners()
    q = p.astype(np.float32) + _seed_offset(seed)
    f = np.floor(q)
    w = q - f
    w = w * w * (3.0 - 2.0 * w)
    i = f.astype(np.int32) & _MASK
    idx = (i[:, 0] << (2 * _TABLE_BITS)) | (i[:, 1] << _TABLE_BITS) | i[:, 2]
    c = table[idx]  # [N,8] float32, corner (dx, dy, dz) at column dx + 2 dy + 4 dz
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    x00 = c[:, 0] + wx * (c[:, 1] - c[:, 0])
    x10 = c[:, 2] + wx * (c[:, 3] - c[:, 2])
    x01 = c[:, 4] + wx * (c[:, 5] - c[:, 4])
    x11 = c[:, 6] + wx * (c[:, 7] - c[:, 6])
    y0 = x00 + wy * (x10 - x00)
    y1 = x01 + wy * (x11 - x01)
    return (y0 + wz * (y1 - y0)).astype(np.float64)


try:  # numba is a core dependency (the cpu renderer's kernels); numpy covers its absence
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without numba
    _noise_kernel = None
else:
    # serial and without the GIL: frames render in threads, beside the renderer's parallel kernels
    @njit(cache=True, nogil=True)
    def _noise_kernel(p, off, table, out):  # pragma: no cover - numba
        three, two = np.float32(3.0), np.float32(2.0)
        for n in range(p.shape[0]):
            q0 = np.float32(p[n, 0]) + off[0]
            q1 = np.float32(p[n, 1]) + off[1]
            q2 = np.float32(p[n, 2]) + off[2]
            f0, f1, f2 = np.floor(q0), np.floor(q1), np.floor(q2)
            w0, w1, w2 = q0 - f0, q1 - f1, q2 - f2
            w0 = w0 * w0 * (three - two * w0)
            w1 = w1 * w1 * (three - two * w1)
            w2 = w2 * w2 * (three - two * w2)
            ix = np.int32(f0) & _MASK
            iy = np.int32(f1) & _MASK
            iz = np.int32(f2) & _MASK
            c = table[(ix << (2 * _TABLE_BITS)) | (iy << _TABLE_BITS) | iz]
            x00 = c[0] + w0 * (c[1] - c[0])
            x10 = c[2] + w0 * (c[3] - c[2])
            x01 = c[4] + w0 * (c[5] - c[4])
            x11 = c[6] + w0 * (c[7] - c[6])
            y0 = x00 + w1 * (x10 - x00)
            y1 = x01 + w1 * (x11 - x01)
            out[n] = y0 + w2 * (y1 - y0)


def fbm(p: np.ndarray, seed: int, octaves: int = 3) -> np.ndarray:
    """Fractal sum of ``octaves`` noise layers, normalised to [0, 1)."""
    total = np.zeros(len(p))
    amp, norm, q = 1.0, 0.0, p
    for o in range(octaves):
        total += amp * value_noise(q, seed + 101 * o)
        norm += amp
        amp *= 0.5
        q = q * 2.03 + 17.17
    return total / norm


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-point blend of colours a, b ([3] or [N,3]) by t [N]."""
    return a + (b - a) * t[:, None]


def _smooth(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass
class Texture:
    """A procedural texture: a kind, its colours and a spatial scale (metres per pattern unit)."""

    kind: str
    """One of the keys of ``KINDS``."""
    colors: np.ndarray
    """[K,3] float colours in [0, 1]; kinds use the first two or three."""
    scale: float = 0.1
    """Size of the pattern's main feature, metres."""
    seed: int = 0
    """Noise seed, different per object so that two objects never share a pattern."""
    axis: int = 0
    """Main direction of directional patterns (wood grain, stripes), 0/1/2 = local x/y/z."""
    extra: dict[str, float] = field(default_factory=dict)
    """Kind-specific parameters."""


def _plain(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    v = fbm(p / t.scale, t.seed) - 0.5
    fine = value_noise(p / max(t.scale * 0.15, MIN_FEATURE), t.seed + 7) - 0.5
    return t.colors[0] * (1.0 + 0.22 * v + 0.08 * fine)[:, None]


def _wood(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    a = t.axis
    u, v = p[:, (a + 1) % 3], p[:, (a + 2) % 3]
    warp = fbm(p / (t.scale * 4), t.seed) * 2.5
    rings = np.sqrt((u + 0.3) ** 2 + (v + 0.7) ** 2) / t.scale * 3.0 + warp
    r = rings - np.floor(rings)
    band = _smooth(0.0, 0.25, r) * (1 - _smooth(0.55, 1.0, r))
    grain_p = p.copy()
    grain_p[:, a] *= 0.05
    grain = value_noise(grain_p / max(t.scale * 0.05, 0.8 * MIN_FEATURE), t.seed + 3)
    col = _mix(t.colors[0], t.colors[1], band)
    return col * (0.9 + 0.2 * grain)[:, None]


def _planks(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    width = t.scale
    length = t.extra.get("length", 1.2)
    row = np.floor(p[:, 1] / width)
    offset = (
        _hash(
            row.astype(np.int64),
            np.zeros_like(row, dtype=np.int64),
            np.zeros_like(row, dtype=np.int64),
            t.seed,
        )
        * length
    )
    col_i = np.floor((p[:, 0] + offset) / length)
    plank_rand = _hash(
        row.astype(np.int64), col_i.astype(np.int64), np.ones_like(row, dtype=np.int64), t.seed
    )
    fy = p[:, 1] / width - row
    fx = (p[:, 0] + offset) / length - col_i
    gap = np.minimum(np.minimum(fy, 1 - fy) * width, np.minimum(fx, 1 - fx) * length)
    seam = _smooth(0.0, 0.006, gap)
    base = _mix(t.colors[0], t.colors[1], plank_rand)
    gp = np.stack([p[:, 0] * 0.08, p[:, 1], p[:, 2]], 1)
    grain = fbm(gp / (width * 0.12) + plank_rand[:, None] * 13.0, t.seed + 5, 2)
    col = base * (0.82 + 0.3 * grain)[:, None]
    return col * (0.45 + 0.55 * seam)[:, None]


def _tiles(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    s = t.scale
    dom = np.argmax(np.abs(n), 1)
    rows = np.arange(len(p))
    u, v = p[rows, (dom + 1) % 3], p[rows, (dom + 2) % 3]
    i, j = np.floor(u / s), np.floor(v / s)
    fi, fj = u / s - i, v / s - j
    d = np.minimum(np.minimum(fi, 1 - fi), np.minimum(fj, 1 - fj)) * s
    grout = _smooth(0.003, 0.008, d)
    k = _hash(i.astype(np.int64), j.astype(np.int64), np.zeros_like(i, dtype=np.int64), t.seed)
    checker = ((i + j) % 2 == 0).astype(np.float64)
    base = _mix(t.colors[0], t.colors[1], 0.7 * checker + 0.3 * k)
    spots = fbm(p / (s * 0.3), t.seed + 9, 2)
    col = base * (0.9 + 0.2 * spots)[:, None]
    return _mix(t.colors[2] if len(t.colors) > 2 else t.colors[0] * 0.5, col, grout)


def _stripes(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    x = p[:, t.axis] / t.scale + 0.3 * fbm(p / (t.scale * 3), t.seed)
    k = np.floor(x).astype(np.int64) % len(t.colors)
    col = t.colors[k]
    edge = np.abs(x - np.round(x))
    col = col * (0.8 + 0.2 * _smooth(0.0, 0.06, edge))[:, None]
    return (
        col * (0.93 + 0.14 * value_noise(p / max(t.scale * 0.2, MIN_FEATURE), t.seed + 1))[:, None]
    )


def _fabric(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    f = 2 * np.pi / t.scale
    weave = 0.5 + 0.25 * (np.sin(p[:, 0] * f) + np.sin((p[:, 1] + p[:, 2]) * f))  # in [0, 1]
    folds = fbm(p / (t.scale * 25), t.seed, 3)
    pattern = _smooth(0.45, 0.55, fbm(p / (t.scale * 8), t.seed + 11, 2))
    base = _mix(t.colors[0], t.colors[1], pattern * t.extra.get("pattern", 0.6))
    return base * (0.84 + 0.12 * weave + 0.25 * (folds - 0.5))[:, None]


def _marble(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    x = (p[:, 0] + 0.6 * p[:, 1] + 0.3 * p[:, 2]) / t.scale + 6.0 * fbm(
        p / (t.scale * 1.5), t.seed, 4
    )
    vein = np.abs(np.sin(x)) ** 0.35
    col = _mix(t.colors[1], t.colors[0], vein)
    return (
        col * (0.95 + 0.1 * value_noise(p / max(t.scale * 0.1, MIN_FEATURE), t.seed + 2))[:, None]
    )


def _dots(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    q = p / t.scale
    c = q - np.round(q)
    r = np.sqrt((c * c).sum(1) - (c * np.abs(n)).sum(1) ** 2)
    dot = 1 - _smooth(0.22, 0.27, r)
    col = _mix(t.colors[0], t.colors[1], dot)
    return col * (0.94 + 0.12 * fbm(p / (t.scale * 2), t.seed))[:, None]


def _painting(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Abstract painting: the colour of the strongest of several noise fields, with brush strokes."""
    k = len(t.colors)
    fields = np.stack([fbm(p / t.scale + 3.1 * i, t.seed + 31 * i, 3) for i in range(k)], 1)
    idx = np.argmax(fields, 1)
    srt = np.sort(fields, 1)
    edge = _smooth(0.0, 0.03, srt[:, -1] - srt[:, -2])
    col = t.colors[idx]
    stroke_p = p.copy()
    stroke_p[:, 2] *= 0.15
    strokes = value_noise(stroke_p / max(t.scale * 0.04, 0.8 * MIN_FEATURE), t.seed + 5)
    return col * (0.55 + 0.45 * edge)[:, None] * (0.85 + 0.3 * strokes)[:, None]


def _sky(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """A window view: sky gradient, clouds, and a band of distant trees at the bottom."""
    h = p[:, 2] / max(t.extra.get("height", 1.0), 1e-6) + 0.5
    sky = _mix(t.colors[1], t.colors[0], np.clip(h, 0, 1))
    cp = p.copy()
    cp[:, 2] *= 2.5
    clouds = _smooth(0.5, 0.75, fbm(cp / t.scale, t.seed, 4))
    col = _mix(sky, np.array([0.97, 0.97, 0.98]), clouds)
    treeline = 0.28 + 0.12 * fbm(p[:, [0, 0, 0]] / (t.scale * 0.4), t.seed + 4, 3)
    trees = h < treeline
    leaf = fbm(p / (t.scale * 0.08), t.seed + 8, 2)
    tree_col = _mix(t.colors[2], t.colors[2] * 0.5, leaf)
    col[trees] = tree_col[trees]
    return col


def _leaves(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    a = fbm(p / t.scale, t.seed, 3)
    b = value_noise(p / max(t.scale * 0.3, 0.8 * MIN_FEATURE), t.seed + 1)
    leaf = _smooth(0.35, 0.65, a)
    col = _mix(t.colors[1], t.colors[0], leaf)
    return col * (0.65 + 0.55 * b)[:, None]


def _book(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Cover colour with a title band on the large faces; cream page lines on the edges."""
    up = np.abs(n[:, 2]) > 0.5
    spine = n[:, 0] < -0.5
    band = np.abs(p[:, 1] - t.extra.get("band", 0.03)) < t.scale * 0.12
    cover = np.where(band[:, None], t.colors[1], t.colors[0])
    cover = cover * (0.92 + 0.16 * fbm(p / 0.02, t.seed, 2))[:, None]
    lines = 0.88 + 0.12 * value_noise(p * np.array([5.0, 5.0, 1.0]) / MIN_FEATURE, t.seed + 3)
    pages = np.array([0.93, 0.9, 0.8]) * lines[:, None]
    return np.where((up | spine)[:, None], cover, pages)


def _screen(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Laptop: dark body; on the front of the screen, a desktop with a few windows."""
    front = n[:, 1] < -0.5
    body = t.colors[0] * (0.9 + 0.2 * value_noise(p / MIN_FEATURE, t.seed))[:, None]
    x, z = p[:, 0] / t.scale, p[:, 2] / t.scale
    desk = _mix(t.colors[1], t.colors[2], np.clip(z * 0.5 + 0.5, 0, 1))
    win = (np.abs(x + 0.3) < 0.35) & (np.abs(z - 0.1) < 0.3)
    win2 = (np.abs(x - 0.35) < 0.25) & (np.abs(z + 0.25) < 0.25)
    txt = (np.sin(z * 60) > 0.3) & (np.abs(x + 0.3) < 0.3)
    scr = desk.copy()
    scr[win] = np.array([0.92, 0.92, 0.95])
    scr[win & txt] = np.array([0.25, 0.25, 0.35])
    scr[win2] = np.array([0.95, 0.8, 0.3])
    inside = (np.abs(x) < 0.92) & (np.abs(z) < 0.88)
    return np.where((front & inside)[:, None], scr, body)


def _cardboard(t: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    base = t.colors[0] * (0.9 + 0.2 * fbm(p / 0.03, t.seed, 3))[:, None]
    tape = (np.abs(p[:, 0]) < t.scale * 0.15) & (n[:, 2] > 0.5)
    base[tape] = t.colors[1]
    label = (
        (np.abs(p[:, 0] - 0.02) < 0.04) & (np.abs(p[:, 2] - 0.0) < 0.03) & (np.abs(n[:, 1]) > 0.5)
    )
    base[label] = np.array([0.95, 0.95, 0.93])
    return base


KINDS = {
    "plain": _plain,
    "wood": _wood,
    "planks": _planks,
    "tiles": _tiles,
    "stripes": _stripes,
    "fabric": _fabric,
    "marble": _marble,
    "dots": _dots,
    "painting": _painting,
    "sky": _sky,
    "leaves": _leaves,
    "book": _book,
    "screen": _screen,
    "cardboard": _cardboard,
}


def albedo(tex: Texture, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Albedo [N,3] in [0,1] of texture ``tex`` at local points p [N,3] with local normals n."""
    if len(p) == 0:
        return np.zeros((0, 3))
    return np.clip(KINDS[tex.kind](tex, p, n), 0.0, 1.0)
