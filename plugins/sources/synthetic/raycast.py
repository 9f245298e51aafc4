"""Exact, vectorised ray casting of boxes, cylinders and spheres (ellipsoids) inside a box room.

Each primitive is a unit shape (box [-1,1]^3, cylinder x^2+y^2 <= 1 with |z| <= 1, unit sphere)
mapped to the world by a rotation ``R`` (local -> world), half extents ``half`` and a centre ``c``.
A ray o + t d is taken into the unit frame by the affine map A = diag(1/half) R^T, which keeps the
ray parameter t, so every intersection is a closed-form root. Rays are built as d = R_wc K^-1
[u+0.5, v+0.5, 1], so t is the OpenCV z-depth directly.

Per frame, every primitive is tested only against the pixels of its projected bounding box, with a
z-buffer; shading is deferred (each pixel is shaded once): Lambertian, view-independent lighting
(so a Gaussian map with one colour per Gaussian can reproduce it), contact shadows on the floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gsg_plugins.sources.synthetic.textures import Texture, albedo

BOX, CYLINDER, SPHERE = 0, 1, 2
_EPS = 1e-6
_NEAR = 0.05


def rows_times(x: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``x @ M`` for points ``x`` [..., 3] and a small ``M`` [3, k], by broadcasting: a BLAS
    matmul would start its own threads for every call, which on 2 cores cost more CPU than the
    product (frames render in threads of their own)."""
    return x[..., 0:1] * M[0] + x[..., 1:2] * M[1] + x[..., 2:3] * M[2]


@dataclass
class Primitive:
    """One world-space primitive of an object (or of the room when ``obj_id`` = 0)."""

    shape: int
    """BOX, CYLINDER or SPHERE."""
    R: np.ndarray
    """[3,3] local -> world rotation."""
    c: np.ndarray
    """[3] centre, world."""
    half: np.ndarray
    """[3] half extents along the local axes (cylinder: radius x, radius y, half height)."""
    obj_id: int
    """Ground-truth object id (0 = room)."""
    texture: Texture
    """Albedo pattern, evaluated in the local metric frame."""
    edge_dark: float = 0.0
    """Boxes: darken this much within 1 cm of an edge (a visible bevel line)."""
    A: np.ndarray = field(init=False, repr=False)
    """[3,3] world -> unit-shape linear map."""
    extent: np.ndarray = field(init=False, repr=False)
    """[3] world-axis half extents of the axis-aligned bounding box."""

    def __post_init__(self) -> None:
        self.R = np.asarray(self.R, dtype=np.float64)
        self.c = np.asarray(self.c, dtype=np.float64)
        self.half = np.asarray(self.half, dtype=np.float64)
        self.A = self.R.T / self.half[:, None]
        M = self.R * self.half[None, :]  # columns = scaled local axes in the world
        if self.shape == BOX:
            self.extent = np.abs(M).sum(1)
        elif self.shape == CYLINDER:
            self.extent = np.sqrt(M[:, 0] ** 2 + M[:, 1] ** 2) + np.abs(M[:, 2])
        else:
            self.extent = np.sqrt((M**2).sum(1))

    @property
    def bbox_min(self) -> np.ndarray:
        return self.c - self.extent

    @property
    def bbox_max(self) -> np.ndarray:
        return self.c + self.extent

    def to_local(self, pts: np.ndarray) -> np.ndarray:
        """World points [N,3] -> unit-shape coordinates [N,3]."""
        return rows_times(pts - self.c, self.A.T)

    def contains(self, pts: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """[N] bool: strictly inside the primitive, shrunk by ``margin`` metres (approximately)."""
        q = self.to_local(pts)
        s = 1.0 - margin / self.half
        if self.shape == BOX:
            return np.all(np.abs(q) < s, 1)
        if self.shape == CYLINDER:
            return (q[:, 0] ** 2 + q[:, 1] ** 2 < min(s[0], s[1]) ** 2) & (np.abs(q[:, 2]) < s[2])
        return (q * q).sum(1) < s.min() ** 2

    def local_normal(self, q: np.ndarray) -> np.ndarray:
        """Outward unit-shape normals [N,3] at unit-frame surface points q [N,3]."""
        if self.shape == BOX:
            ax = np.argmax(np.abs(q), 1)
            nl = np.zeros_like(q)
            nl[np.arange(len(q)), ax] = np.sign(q[np.arange(len(q)), ax])
            return nl
        if self.shape == CYLINDER:
            r = np.sqrt(q[:, 0] ** 2 + q[:, 1] ** 2)
            side = np.abs(r - 1.0) < np.abs(np.abs(q[:, 2]) - 1.0)
            nl = np.zeros_like(q)
            nl[:, 0] = np.where(side, q[:, 0] / np.maximum(r, 1e-9), 0.0)
            nl[:, 1] = np.where(side, q[:, 1] / np.maximum(r, 1e-9), 0.0)
            nl[:, 2] = np.where(side, 0.0, np.sign(q[:, 2]))
            return nl
        return q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)

    def world_normal(self, nl: np.ndarray) -> np.ndarray:
        """Unit-shape normals -> unit world normals (inverse transpose of A)."""
        nw = rows_times(nl, self.A)  # (A^T n)^T = n^T A
        return nw / np.maximum(np.linalg.norm(nw, axis=1, keepdims=True), 1e-12)


def intersect(shape: int, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Nearest entry t of rays o [3] + t d (unit frame) into the unit shape; inf = miss.

    ``d`` is [...,3] (or a tuple of three [...] component arrays); the result has shape [...].
    Rays that start inside the shape do not hit it (no camera is ever inside an object).
    """
    dx, dy, dz = (d[..., 0], d[..., 1], d[..., 2]) if isinstance(d, np.ndarray) else d
    ox, oy, oz = (float(v) for v in o)
    if shape == BOX:
        tn = None
        tf = None
        for oc, dc in ((ox, dx), (oy, dy), (oz, dz)):
            inv = 1.0 / np.where(np.abs(dc) < 1e-12, 1e-12, dc)
            sgn = np.where(inv > 0, 1.0, -1.0)
            t_near = (-sgn - oc) * inv
            t_far = (sgn - oc) * inv
            tn = t_near if tn is None else np.maximum(tn, t_near)
            tf = t_far if tf is None else np.minimum(tf, t_far)
        ok = (tf >= tn) & (tn > _EPS)
        return np.where(ok, tn, np.inf)
    if shape == CYLINDER:
        a = dx * dx + dy * dy
        b = 2.0 * (ox * dx + oy * dy)
        c = ox * ox + oy * oy - 1.0
        disc = b * b - 4.0 * a * c
        par = a < 1e-14
        sq = np.sqrt(np.maximum(disc, 0.0))
        a2 = 2.0 * np.where(par, 1.0, a)
        ts0 = np.where(par, -np.inf, (-b - sq) / a2)
        ts1 = np.where(par, np.inf, (-b + sq) / a2)
        side_ok = (c <= 0) if np.ndim(disc) == 0 else np.where(par, c <= 0, disc >= 0)
        inv = 1.0 / np.where(np.abs(dz) < 1e-12, 1e-12, dz)
        sgn = np.where(inv > 0, 1.0, -1.0)
        tn = np.maximum(ts0, (-sgn - oz) * inv)
        tf = np.minimum(ts1, (sgn - oz) * inv)
        ok = side_ok & (tf >= tn) & (tn > _EPS)
        return np.where(ok, tn, np.inf)
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - 1.0
    if c <= 0:
        return np.full(np.shape(a), np.inf)
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    ok = (disc >= 0) & (t > _EPS)
    return np.where(ok, t, np.inf)


@dataclass
class FloorShadow:
    """Soft contact shadow of something standing on the floor: a rotated rectangle footprint."""

    center: np.ndarray
    """[2] x, y."""
    half: np.ndarray
    """[2] half sizes along the footprint's own axes."""
    yaw: float
    """Rotation of the footprint about z, radians."""
    strength: float = 0.45


@dataclass
class Room:
    """An axis-aligned box room, x in [-sx/2, sx/2], y in [-sy/2, sy/2], z in [0, sz]."""

    size: np.ndarray
    """[3] metres."""
    textures: list[Texture]
    """Six: wall x-, wall x+, wall y-, wall y+, floor, ceiling."""
    shadows: list[FloorShadow] = field(default_factory=list)

    @property
    def lo(self) -> np.ndarray:
        return np.array([-self.size[0] / 2, -self.size[1] / 2, 0.0])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.size[0] / 2, self.size[1] / 2, self.size[2]])


@dataclass
class Lighting:
    """View-independent lighting: ambient + hemisphere + one directional + point lights."""

    ambient: float = 0.38
    sky: float = 0.12
    """Extra light on upward-facing surfaces."""
    sun_dir: np.ndarray = field(default_factory=lambda: np.array([0.45, -0.35, -0.82]))
    """Direction the directional light travels (world)."""
    sun: float = 0.32
    points: list[tuple[np.ndarray, float]] = field(default_factory=list)
    """(position [3], intensity) of point lights (intensity at 1 m)."""


@dataclass
class RayCast:
    """The geometric result of casting one frame: z-depth, hit primitive and pixel rays."""

    depth: np.ndarray
    """[H,W] float64 z-depth, metres."""
    prim: np.ndarray
    """[H,W] int32 index into the primitive list, -1-f for room face f."""
    dirs: np.ndarray
    """[H,W,3] world ray directions with camera-z component 1."""
    origin: np.ndarray
    """[3] camera centre."""


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """[H,W,3] camera-frame directions through pixel centres, z = 1."""
    u = (np.arange(width) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(height) + 0.5 - K[1, 2]) / K[1, 1]
    d = np.empty((height, width, 3))
    d[:, :, 0] = u[None, :]
    d[:, :, 1] = v[:, None]
    d[:, :, 2] = 1.0
    return d


_SIGNS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
_EDGES = np.array(
    [(a, b) for a in range(8) for b in range(a + 1, 8) if np.abs(_SIGNS[a] - _SIGNS[b]).sum() == 2]
)


def _screen_rect(p: Primitive, T_cw: np.ndarray, K: np.ndarray, W: int, H: int):
    """Pixel rectangle (v0, v1, u0, u1) covering the primitive's oriented box, or None.

    The box is clipped against the near plane, so a box that reaches behind the camera still gets
    the exact bound of its visible part.
    """
    corners = p.c + (_SIGNS * p.half) @ p.R.T
    pc = corners @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    front = z >= _NEAR
    if not front.any():
        return None
    pts = pc[front]
    if not front.all():
        a, b = _EDGES[:, 0], _EDGES[:, 1]
        cross = front[a] != front[b]
        if cross.any():
            a, b = a[cross], b[cross]
            w = (_NEAR - z[a]) / (z[b] - z[a])
            pts = np.concatenate([pts, pc[a] + (pc[b] - pc[a]) * w[:, None]])
    u = K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2]
    v = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]
    u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 1, W)
    v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 1, H)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def cast(
    prims: list[Primitive],
    room: Room,
    T_wc: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    cam_rays: np.ndarray | None = None,
) -> RayCast:
    """Cast one pinhole frame (camera-to-world ``T_wc``, intrinsics ``K``) against the scene."""
    if cam_rays is None:
        cam_rays = pixel_rays(K, width, height)
    Rwc = T_wc[:3, :3]
    o = T_wc[:3, 3].astype(np.float64)
    dirs = rows_times(cam_rays, Rwc.T)  # [H,W,3]
    # the room: exit point of the ray from the inside of its box
    lo, hi = room.lo, room.hi
    d_safe = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
    t_axes = np.where(dirs > 0, (hi - o) / d_safe, (lo - o) / d_safe)  # [H,W,3]
    axis = np.argmin(t_axes, 2)
    depth = np.take_along_axis(t_axes, axis[..., None], 2)[..., 0]
    positive = np.take_along_axis(dirs, axis[..., None], 2)[..., 0] > 0
    face = 2 * axis + positive.astype(np.int64)  # 0 x-, 1 x+, 2 y-, 3 y+, 4 z- (floor), 5 z+
    prim = (-1 - face).astype(np.int32)
    T_cw = np.linalg.inv(T_wc)
    comps = (
        np.ascontiguousarray(dirs[..., 0]),
        np.ascontiguousarray(dirs[..., 1]),
        np.ascontiguousarray(dirs[..., 2]),
    )
    for k, p in enumerate(prims):
        rect = _screen_rect(p, T_cw, K, width, height)
        if rect is None:
            continue
        v0, v1, u0, u1 = rect
        cx, cy, cz = comps[0][v0:v1, u0:u1], comps[1][v0:v1, u0:u1], comps[2][v0:v1, u0:u1]
        A = p.A
        dl = (
            A[0, 0] * cx + A[0, 1] * cy + A[0, 2] * cz,
            A[1, 0] * cx + A[1, 1] * cy + A[1, 2] * cz,
            A[2, 0] * cx + A[2, 1] * cy + A[2, 2] * cz,
        )
        t = intersect(p.shape, A @ (o - p.c), dl)
        sub = depth[v0:v1, u0:u1]
        better = t < sub
        if better.any():
            sub[better] = t[better]
            prim[v0:v1, u0:u1][better] = k
    return RayCast(depth, prim, dirs, o)


@dataclass
class Shaded:
    """A rendered frame."""

    rgb: np.ndarray
    """[H,W,3] uint8."""
    depth: np.ndarray
    """[H,W] float32 z-depth, metres."""
    ids: np.ndarray
    """[H,W] int32 object id (0 = room)."""
    cos_incidence: np.ndarray
    """[H,W] float32 |cos| of the angle between the ray and the surface normal."""


def _room_normal(face: int) -> np.ndarray:
    n = np.zeros(3)
    n[face // 2] = -1.0 if face % 2 else 1.0  # inward
    return n


def _light(points: np.ndarray, normals: np.ndarray, lighting: Lighting) -> np.ndarray:
    """[N] diffuse irradiance at world points with world normals."""
    sun = -lighting.sun_dir / np.linalg.norm(lighting.sun_dir)
    e = lighting.ambient + lighting.sky * (0.5 + 0.5 * normals[:, 2])
    e = e + lighting.sun * np.maximum(rows_times(normals, sun[:, None])[:, 0], 0.0)
    for pos, power in lighting.points:
        v = pos - points
        dist2 = (v * v).sum(1)
        cos = np.maximum((normals * v).sum(1) / np.sqrt(np.maximum(dist2, 1e-12)), 0.0)
        e = e + power * cos / (1.0 + dist2)
    return e


def _floor_occlusion(pts: np.ndarray, room: Room) -> np.ndarray:
    """[N] multiplicative darkening of floor points by the objects standing on it."""
    f = np.ones(len(pts))
    for s in room.shadows:
        c, sn = np.cos(s.yaw), np.sin(s.yaw)
        dx, dy = pts[:, 0] - s.center[0], pts[:, 1] - s.center[1]
        qx, qy = np.abs(c * dx + sn * dy) - s.half[0], np.abs(-sn * dx + c * dy) - s.half[1]
        dist = np.sqrt(np.maximum(qx, 0) ** 2 + np.maximum(qy, 0) ** 2)
        f *= 1.0 - s.strength * np.exp(-dist / 0.09)
    return f


def _corner_occlusion(pts: np.ndarray, face: int, room: Room) -> np.ndarray:
    """[N] soft darkening of room surfaces near the room's edges (ambient occlusion)."""
    lo, hi = room.lo, room.hi
    own = face // 2
    f = np.ones(len(pts))
    for ax in range(3):
        if ax == own:
            continue
        dist = np.minimum(pts[:, ax] - lo[ax], hi[ax] - pts[:, ax])
        f *= 1.0 - 0.22 * np.exp(-np.maximum(dist, 0.0) / 0.18)
    return f


def _edge_factor(p: Primitive, q: np.ndarray, nl: np.ndarray) -> np.ndarray:
    """Darken box points within 1 cm (metric) of an edge of the face they lie on."""
    dist = (1.0 - np.abs(q)) * p.half  # metric distance to each face plane
    dist = np.where(np.abs(nl) > 0.5, np.inf, dist)
    near = dist.min(1)
    return 1.0 - p.edge_dark * (1.0 - np.clip(near / 0.01, 0.0, 1.0))


def shade(rc: RayCast, prims: list[Primitive], room: Room, lighting: Lighting) -> Shaded:
    """Deferred shading of a cast frame: albedo x view-independent irradiance."""
    rgb, ids, cos_inc = shade_linear(rc, prims, room, lighting)
    return Shaded(quantize(rgb), rc.depth.astype(np.float32), ids, cos_inc)


def quantize(rgb: np.ndarray) -> np.ndarray:
    """[H,W,3] float colour in [0, 1] -> uint8 (rounded, clipped)."""
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)


def shade_linear(
    rc: RayCast,
    prims: list[Primitive],
    room: Room,
    lighting: Lighting,
    incidence_at: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shade a cast frame: [H,W,3] float64 colour, [H,W] int32 object ids, [H,W] float32 |cos|.

    incidence_at: [H,W] bool, where |cos| is needed (None = everywhere; elsewhere it is 1).
    """
    H, W = rc.depth.shape
    flat_prim = rc.prim.reshape(-1)
    pts_all = rc.origin + rc.dirs.reshape(-1, 3) * rc.depth.reshape(-1, 1)
    dirs = rc.dirs.reshape(-1, 3)
    rgb = np.zeros((H * W, 3))
    ids = np.zeros(H * W, dtype=np.int32)
    cos_inc = np.ones(H * W)
    need = None if incidence_at is None else incidence_at.reshape(-1)
    order = np.argsort(flat_prim, kind="stable")
    keys, starts = np.unique(flat_prim[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    for key, s0, s1 in zip(keys, starts, ends, strict=False):
        idx = order[s0:s1]
        pw = pts_all[idx]
        if key < 0:
            face = -1 - int(key)
            nw = np.broadcast_to(_room_normal(face), pw.shape)
            col = albedo(room.textures[face], pw, nw)
            occ = _corner_occlusion(pw, face, room)
            if face == 4:
                occ = occ * _floor_occlusion(pw, room)
            col = col * occ[:, None]
        else:
            p = prims[int(key)]
            q = p.to_local(pw)
            nl = p.local_normal(q)
            nw = p.world_normal(nl)
            col = albedo(p.texture, q * p.half, nl)
            if p.shape == BOX and p.edge_dark > 0:
                col = col * _edge_factor(p, q, nl)[:, None]
            ids[idx] = p.obj_id
        e = _light(pw, nw, lighting)
        rgb[idx] = col * e[:, None]
        if need is not None:
            sel = need[idx]
            idx, nw = idx[sel], nw[sel]
        dn = dirs[idx] / np.linalg.norm(dirs[idx], axis=1, keepdims=True)
        cos_inc[idx] = np.abs((dn * nw).sum(1))
    return rgb.reshape(H, W, 3), ids.reshape(H, W), cos_inc.reshape(H, W).astype(np.float32)


def render_frame(
    prims: list[Primitive],
    room: Room,
    lighting: Lighting,
    T_wc: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    samples: int = 1,
) -> Shaded:
    """Cast and shade one frame with ``samples`` x ``samples`` colour rays per pixel.

    The colour of a pixel is the mean over a regular grid of sub-pixel rays (a box filter over the
    pixel's area, as a camera pixel integrates light); depth, object id and incidence are those of
    the ray through the pixel's centre, so geometry and masks stay exact and unmixed.
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if samples == 1:
        return shade(cast(prims, room, T_wc, K, width, height), prims, room, lighting)
    s = samples
    K_fine = K.astype(np.float64).copy()
    K_fine[:2, :] *= s  # sub-pixel (i, j) of pixel (u, v) is pixel (u*s + i, v*s + j) of this grid
    fine = cast(prims, room, T_wc, K_fine, width * s, height * s)
    c = s // 2  # for odd s, this sub-pixel ray passes through the pixel's centre
    centre_rays = np.zeros((height * s, width * s), dtype=bool)  # where |cos| is needed
    if s % 2 == 1:
        centre_rays[c::s, c::s] = True
    rgb, ids, cos_inc = shade_linear(fine, prims, room, lighting, incidence_at=centre_rays)
    colour = rgb.reshape(height, s, width, s, 3).mean((1, 3))
    if s % 2 == 1:
        depth = fine.depth[c::s, c::s]
        ids, cos_inc = ids[c::s, c::s], cos_inc[c::s, c::s]
    else:
        centre = cast(prims, room, T_wc, K, width, height)
        _, ids, cos_inc = shade_linear(centre, prims, room, lighting)
        depth = centre.depth
    return Shaded(
        quantize(colour),
        np.ascontiguousarray(depth, dtype=np.float32),
        np.ascontiguousarray(ids),
        np.ascontiguousarray(cos_inc),
    )
