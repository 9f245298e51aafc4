"""Object builders of the synthetic scenes: furniture (assets), standalone objects, small objects.

Each builder returns a :class:`Shape`: primitives in the object's own frame (origin at the centre
of its footprint on the surface it stands on, z up, the back towards local +y so that it can stand
against a wall), its footprint, height, and the surfaces other objects can be put on.
"""

from __future__ import annotations

import colorsys
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gsg_plugins.sources.synthetic.raycast import BOX, CYLINDER, SPHERE
from gsg_plugins.sources.synthetic.textures import Texture

ASSET_LABELS = ("table", "desk", "cabinet", "sofa", "bed", "shelf", "counter")
ORDINARY_LABELS = ("book", "cup", "bottle", "bowl", "laptop", "pillow", "plant", "box", "vase")
STANDALONE_LABELS = ("picture", "window", "door", "stool", "floor lamp")
CLASS_NAMES = ("background", *ASSET_LABELS, *ORDINARY_LABELS, *STANDALONE_LABELS)
"""Class index 0 is the room (background); the rest are every label a scene can hold."""

SOFT_OK = ("pillow", "book", "laptop")
"""Labels that may lie on soft surfaces (sofa seat, bed)."""


@dataclass
class Part:
    """One primitive in the object's frame."""

    shape: int
    center: np.ndarray
    half: np.ndarray
    texture: Texture
    rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    """[3,3] part -> object rotation."""
    edge_dark: float = 0.0


@dataclass
class Surface:
    """A horizontal rectangle in the object frame that can hold small objects."""

    x0: float
    x1: float
    y0: float
    y1: float
    z: float
    soft: bool = False
    """Sofa seats and beds: only pillows, books and laptops go there."""

    @property
    def area(self) -> float:
        return max(self.x1 - self.x0, 0.0) * max(self.y1 - self.y0, 0.0)


@dataclass
class Shape:
    parts: list[Part]
    half_xy: tuple[float, float]
    """Footprint half sizes along the object's x and y."""
    height: float
    surfaces: list[Surface] = field(default_factory=list)


# -- small helpers ------------------------------------------------------------------------------


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v))


def rand_color(rng: np.random.Generator, s=(0.3, 0.8), v=(0.35, 0.9)) -> np.ndarray:
    return hsv(rng.random(), rng.uniform(*s), rng.uniform(*v))


def tex(
    rng: np.random.Generator, kind: str, colors, scale: float, axis: int = 0, **extra
) -> Texture:
    return Texture(
        kind,
        np.asarray(colors, dtype=np.float64).reshape(-1, 3),
        scale,
        int(rng.integers(1, 2**30)),
        axis,
        dict(extra),
    )


def box(c, h, t: Texture, rot=None, edge: float = 0.3) -> Part:
    return Part(
        BOX, np.asarray(c, float), np.asarray(h, float), t, np.eye(3) if rot is None else rot, edge
    )


def cyl(c, r: float, hh: float, t: Texture, ry: float | None = None) -> Part:
    return Part(CYLINDER, np.asarray(c, float), np.array([r, r if ry is None else ry, hh]), t)


def sph(c, radii, t: Texture) -> Part:
    return Part(SPHERE, np.asarray(c, float), np.asarray(radii, float), t)


WOODS = [
    ((0.58, 0.38, 0.21), (0.42, 0.25, 0.13)),
    ((0.78, 0.62, 0.42), (0.64, 0.47, 0.29)),
    ((0.37, 0.23, 0.14), (0.26, 0.15, 0.08)),
    ((0.84, 0.78, 0.68), (0.72, 0.64, 0.52)),
    ((0.66, 0.45, 0.30), (0.50, 0.31, 0.20)),
]


def wood(rng: np.random.Generator, axis: int = 0) -> Texture:
    a, b = WOODS[int(rng.integers(len(WOODS)))]
    j = rng.uniform(0.9, 1.08)
    return tex(rng, "wood", [np.array(a) * j, np.array(b) * j], rng.uniform(0.05, 0.09), axis)


def painted(rng: np.random.Generator) -> Texture:
    return tex(rng, "plain", [rand_color(rng, (0.1, 0.5), (0.55, 0.92))], rng.uniform(0.08, 0.2))


def fabric(rng: np.random.Generator) -> Texture:
    c0 = rand_color(rng, (0.25, 0.7), (0.35, 0.8))
    c1 = np.clip(c0 * rng.uniform(0.6, 0.8) + rng.uniform(-0.1, 0.1, 3), 0, 1)
    return tex(rng, "fabric", [c0, c1], rng.uniform(0.015, 0.025), pattern=rng.uniform(0.3, 0.9))


def metal(rng: np.random.Generator) -> Texture:
    g = rng.uniform(0.55, 0.8)
    return tex(rng, "plain", [[g, g, g * 1.03]], 0.02)


def patterned(rng: np.random.Generator, base_v=(0.5, 0.95)) -> Texture:
    """A random decorative pattern (ceramics, boxes, vases)."""
    kind = ["stripes", "dots", "marble", "plain", "tiles"][int(rng.integers(5))]
    cols = [rand_color(rng, (0.2, 0.85), base_v) for _ in range(3)]
    scale = {"stripes": 0.02, "dots": 0.03, "marble": 0.03, "plain": 0.05, "tiles": 0.03}[kind]
    return tex(rng, kind, cols, scale * rng.uniform(0.8, 1.3), axis=2)


# -- assets -------------------------------------------------------------------------------------


def build_table(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(1.0, 1.5), rng.uniform(0.7, 0.9), rng.uniform(0.72, 0.78)
    top = wood(rng)
    legs_t = wood(rng, axis=2) if rng.random() < 0.5 else metal(rng)
    th = 0.04
    parts = [box((0, 0, h - th / 2), (w / 2, d / 2, th / 2), top)]
    round_legs = rng.random() < 0.5
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = (sx * (w / 2 - 0.07), sy * (d / 2 - 0.07), (h - th) / 2)
            if round_legs:
                parts.append(cyl(c, 0.025, (h - th) / 2, legs_t))
            else:
                parts.append(box(c, (0.025, 0.025, (h - th) / 2), legs_t, edge=0.15))
    return Shape(parts, (w / 2, d / 2), h, [Surface(-w / 2, w / 2, -d / 2, d / 2, h)])


def build_desk(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(1.1, 1.4), rng.uniform(0.6, 0.7), 0.75
    top, body = wood(rng), painted(rng)
    handle = metal(rng)
    th = 0.035
    dw = 0.4
    parts = [
        box((0, 0, h - th / 2), (w / 2, d / 2, th / 2), top),
        box((w / 2 - dw / 2, 0.0, (h - th) / 2), (dw / 2, d / 2 - 0.02, (h - th) / 2), body),
        box((-w / 2 + 0.02, 0.0, (h - th) / 2), (0.02, d / 2 - 0.02, (h - th) / 2), body),
        box((0.0, d / 2 - 0.04, 0.45), (w / 2 - 0.05, 0.01, 0.22), body),
    ]
    for i in range(3):
        z = 0.12 + i * 0.22
        parts.append(
            box((w / 2 - dw / 2, -d / 2 + 0.015, z), (0.07, 0.008, 0.01), handle, edge=0.0)
        )
    return Shape(parts, (w / 2, d / 2), h, [Surface(-w / 2, w / 2, -d / 2, d / 2, h)])


def build_cabinet(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(0.6, 1.1), rng.uniform(0.4, 0.5), rng.uniform(0.8, 0.95)
    body = painted(rng) if rng.random() < 0.5 else wood(rng, axis=2)
    door = painted(rng) if rng.random() < 0.6 else wood(rng, axis=2)
    handle = metal(rng)
    parts = [
        box(
            (0, 0.0, 0.05),
            (w / 2 - 0.02, d / 2 - 0.03, 0.05),
            tex(rng, "plain", [[0.15, 0.15, 0.15]], 0.1),
        ),
        box((0, 0.01, (h + 0.1) / 2), (w / 2, d / 2 - 0.01, (h - 0.1) / 2), body),
    ]
    n = 2 if w > 0.75 else 1
    dw = (w - 0.04) / n
    for i in range(n):
        cx = -w / 2 + 0.02 + dw * (i + 0.5)
        parts.append(
            box(
                (cx, -d / 2 + 0.005, (h + 0.1) / 2),
                (dw / 2 - 0.01, 0.008, (h - 0.16) / 2),
                door,
                edge=0.5,
            )
        )
        hx = cx + (dw / 2 - 0.06) * (1 if i == 0 and n == 2 else -1)
        parts.append(cyl((hx, -d / 2 - 0.012, h * 0.6), 0.008, 0.06, handle))
    return Shape(parts, (w / 2, d / 2), h, [Surface(-w / 2, w / 2, -d / 2, d / 2, h)])


def build_sofa(rng: np.random.Generator) -> Shape:
    w, d = rng.uniform(1.6, 2.1), rng.uniform(0.8, 0.92)
    fab = fabric(rng)
    cush = fabric(rng) if rng.random() < 0.4 else fab
    seat_h, back_h, arm_h, arm_w = 0.3, rng.uniform(0.75, 0.85), 0.6, 0.16
    back_d = 0.18
    parts = [
        box((0, 0, seat_h / 2), (w / 2, d / 2, seat_h / 2), fab, edge=0.2),
        box((0, d / 2 - back_d / 2, back_h / 2), (w / 2, back_d / 2, back_h / 2), fab, edge=0.2),
    ]
    for sx in (-1, 1):
        parts.append(
            box(
                (sx * (w / 2 - arm_w / 2), 0, arm_h / 2),
                (arm_w / 2, d / 2, arm_h / 2),
                fab,
                edge=0.2,
            )
        )
    n = 2 if w < 1.9 else 3
    inner = w - 2 * arm_w
    cw = inner / n
    seat_d = d - back_d
    ch = 0.14
    for i in range(n):
        cx = -inner / 2 + cw * (i + 0.5)
        parts.append(
            box(
                (cx, -d / 2 + seat_d / 2, seat_h + ch / 2),
                (cw / 2 - 0.006, seat_d / 2, ch / 2),
                cush,
                edge=0.35,
            )
        )
    top = seat_h + ch
    surf = Surface(-inner / 2, inner / 2, -d / 2 + 0.05, d / 2 - back_d, top, soft=True)
    return Shape(parts, (w / 2, d / 2), back_h, [surf])


def build_bed(rng: np.random.Generator) -> Shape:
    w, L = rng.uniform(1.4, 1.6), rng.uniform(1.95, 2.1)
    frame = wood(rng, axis=1)
    sheet = tex(rng, "fabric", [[0.92, 0.91, 0.88], [0.82, 0.82, 0.8]], 0.018, pattern=0.3)
    blanket = (
        fabric(rng)
        if rng.random() < 0.5
        else tex(
            rng,
            "stripes",
            [rand_color(rng), rand_color(rng), [0.9, 0.88, 0.85]],
            rng.uniform(0.05, 0.12),
            axis=0,
        )
    )
    fh, mh = 0.3, 0.2
    parts = [
        box((0, 0, fh / 2), (w / 2, L / 2, fh / 2), frame),
        box((0, 0, fh + mh / 2), (w / 2 - 0.03, L / 2 - 0.03, mh / 2), sheet, edge=0.2),
        box((0, L / 2 + 0.03, 0.5), (w / 2 + 0.02, 0.03, 0.5), frame),
        box((0, -L * 0.12, fh + mh + 0.015), (w / 2 - 0.01, L * 0.36, 0.02), blanket, edge=0.2),
    ]
    top = fh + mh
    surf = Surface(-w / 2 + 0.1, w / 2 - 0.1, L * 0.24, L / 2 - 0.08, top, soft=True)
    return Shape(parts, (w / 2 + 0.02, L / 2 + 0.06), 1.0, [surf])


def build_shelf(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.32, 0.4), rng.uniform(0.9, 1.1)
    board = wood(rng) if rng.random() < 0.6 else painted(rng)
    t = 0.02
    parts = [
        box((-w / 2 + t / 2, 0, h / 2), (t / 2, d / 2, h / 2), board),
        box((w / 2 - t / 2, 0, h / 2), (t / 2, d / 2, h / 2), board),
        box((0, 0, h - t / 2), (w / 2, d / 2, t / 2), board),
        box((0, 0, 0.04), (w / 2 - t, d / 2, 0.04), board),
        box((0, d / 2 - 0.005, h / 2), (w / 2 - t, 0.005, h / 2 - t), painted(rng)),
    ]
    levels = [0.08, 0.08 + (h - 0.1) / 3, 0.08 + 2 * (h - 0.1) / 3]
    for z in levels[1:]:
        parts.append(box((0, 0, z), (w / 2 - t, d / 2 - 0.01, t / 2), board))
    # rows of books inside, part of the shelf itself
    for z in levels:
        x = -w / 2 + t + 0.02
        space = (h - 0.1) / 3 - 0.05
        while x < w / 2 - t - 0.06:
            bw = rng.uniform(0.02, 0.045)
            bh = rng.uniform(0.6, 0.95) * space
            if rng.random() < 0.15:
                x += rng.uniform(0.04, 0.12)
                continue
            col = rand_color(rng, (0.3, 0.8), (0.3, 0.85))
            parts.append(
                box(
                    (x + bw / 2, 0.0, z + t / 2 + bh / 2),
                    (bw / 2 - 0.001, d / 2 - 0.06, bh / 2),
                    tex(rng, "stripes", [col, col * 0.6, col], 0.02, axis=2),
                    edge=0.2,
                )
            )
            x += bw
    return Shape(parts, (w / 2, d / 2), h, [Surface(-w / 2, w / 2, -d / 2, d / 2, h)])


def build_counter(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(1.5, 2.0), 0.62, 0.9
    base = painted(rng)
    top = tex(rng, "marble", [[0.92, 0.91, 0.88], rand_color(rng, (0.0, 0.3), (0.3, 0.6))], 0.05)
    handle = metal(rng)
    parts = [
        box(
            (0, 0.02, 0.05),
            (w / 2 - 0.02, d / 2 - 0.06, 0.05),
            tex(rng, "plain", [[0.12, 0.12, 0.12]], 0.1),
        ),
        box((0, 0.02, (h - 0.04 + 0.1) / 2), (w / 2 - 0.02, d / 2 - 0.04, (h - 0.14) / 2), base),
        box((0, 0, h - 0.02), (w / 2, d / 2, 0.02), top, edge=0.2),
    ]
    n = max(2, int(w / 0.5))
    dw = (w - 0.06) / n
    for i in range(n):
        cx = -w / 2 + 0.03 + dw * (i + 0.5)
        parts.append(
            box((cx, -d / 2 + 0.03, h - 0.12), (dw / 2 - 0.01, 0.006, 0.06), base, edge=0.5)
        )
        parts.append(box((cx, -d / 2 + 0.03, 0.42), (dw / 2 - 0.01, 0.006, 0.26), base, edge=0.5))
        parts.append(box((cx, -d / 2 + 0.018, h - 0.12), (0.06, 0.008, 0.008), handle, edge=0.0))
    return Shape(parts, (w / 2, d / 2), h, [Surface(-w / 2, w / 2, -d / 2, d / 2, h)])


# -- standalone ---------------------------------------------------------------------------------


def build_picture(rng: np.random.Generator) -> Shape:
    w, h = rng.uniform(0.4, 0.9), rng.uniform(0.3, 0.65)
    fr = rng.uniform(0.02, 0.045)
    frame = (
        wood(rng)
        if rng.random() < 0.5
        else tex(rng, "plain", [rand_color(rng, (0, 0.3), (0.1, 0.9))], 0.05)
    )
    cols = [rand_color(rng, (0.35, 0.95), (0.3, 0.95)) for _ in range(int(rng.integers(3, 6)))]
    art = tex(rng, "painting", cols, rng.uniform(0.06, 0.14))
    parts = [
        box((0, 0, h / 2), (w / 2, 0.015, h / 2), frame, edge=0.3),
        box((0, -0.006, h / 2), (w / 2 - fr, 0.012, h / 2 - fr), art, edge=0.0),
    ]
    return Shape(parts, (w / 2, 0.018), h)


def build_window(rng: np.random.Generator) -> Shape:
    w, h = rng.uniform(0.9, 1.3), rng.uniform(1.0, 1.2)
    frame = tex(rng, "plain", [[0.93, 0.93, 0.92]], 0.05)
    sky = tex(rng, "sky", [[0.45, 0.62, 0.9], [0.75, 0.85, 0.97], [0.2, 0.4, 0.15]], 0.35, height=h)
    f = 0.05
    parts = [box((0, 0.0, h / 2), (w / 2 - f, 0.01, h / 2 - f), sky, edge=0.0)]
    parts += [
        box((0, -0.01, f / 2), (w / 2, 0.03, f / 2), frame),
        box((0, -0.01, h - f / 2), (w / 2, 0.03, f / 2), frame),
        box((-w / 2 + f / 2, -0.01, h / 2), (f / 2, 0.03, h / 2), frame),
        box((w / 2 - f / 2, -0.01, h / 2), (f / 2, 0.03, h / 2), frame),
        box((0, -0.01, h / 2), (0.015, 0.02, h / 2 - f), frame),
        box((0, -0.06, -0.01), (w / 2 + 0.05, 0.07, 0.015), frame),  # sill
    ]
    return Shape(parts, (w / 2 + 0.05, 0.07), h)


def build_door(rng: np.random.Generator) -> Shape:
    w, h = 0.86, 2.04
    panel = wood(rng, axis=2) if rng.random() < 0.6 else painted(rng)
    frame = tex(rng, "plain", [[0.9, 0.89, 0.86]], 0.05)
    knob = metal(rng)
    parts = [
        box((0, 0.0, h / 2), (w / 2, 0.02, h / 2), panel, edge=0.3),
        box((-w / 2 - 0.03, -0.005, (h + 0.05) / 2), (0.03, 0.03, (h + 0.05) / 2), frame),
        box((w / 2 + 0.03, -0.005, (h + 0.05) / 2), (0.03, 0.03, (h + 0.05) / 2), frame),
        box((0, -0.005, h + 0.025), (w / 2 + 0.06, 0.03, 0.025), frame),
        sph((w / 2 - 0.08, -0.05, 1.0), (0.03, 0.03, 0.03), knob),
        cyl((w / 2 - 0.08, -0.025, 1.0), 0.012, 0.012, knob),
    ]
    # raised panels
    for z0, z1 in ((0.15, 0.95), (1.1, 1.9)):
        parts.append(
            box((0, -0.022, (z0 + z1) / 2), (w / 2 - 0.1, 0.004, (z1 - z0) / 2), panel, edge=0.6)
        )
    return Shape(parts, (w / 2 + 0.06, 0.05), h + 0.05)


def build_stool(rng: np.random.Generator) -> Shape:
    h, r = rng.uniform(0.45, 0.65), rng.uniform(0.16, 0.2)
    seat = wood(rng) if rng.random() < 0.5 else fabric(rng)
    leg = metal(rng) if rng.random() < 0.5 else wood(rng, axis=2)
    parts = [cyl((0, 0, h - 0.025), r, 0.025, seat)]
    for k in range(4):
        a = np.pi / 4 + k * np.pi / 2
        parts.append(
            cyl(
                (0.7 * r * np.cos(a), 0.7 * r * np.sin(a), (h - 0.05) / 2),
                0.015,
                (h - 0.05) / 2,
                leg,
            )
        )
    parts.append(cyl((0, 0, 0.2), 0.7 * r, 0.008, leg))
    return Shape(parts, (r, r), h)


def build_floor_lamp(rng: np.random.Generator) -> Shape:
    h = rng.uniform(1.45, 1.65)
    m = metal(rng) if rng.random() < 0.5 else tex(rng, "plain", [[0.12, 0.12, 0.12]], 0.05)
    shade_t = tex(
        rng,
        "fabric",
        [rand_color(rng, (0.05, 0.4), (0.75, 0.95)), [0.85, 0.82, 0.75]],
        0.015,
        pattern=0.2,
    )
    rs = rng.uniform(0.17, 0.22)
    parts = [
        cyl((0, 0, 0.015), 0.16, 0.015, m),
        cyl((0, 0, (h - 0.15) / 2), 0.015, (h - 0.15) / 2, m),
        cyl((0, 0, h - 0.15), rs, 0.15, shade_t),
    ]
    return Shape(parts, (max(rs, 0.16), max(rs, 0.16)), h)


# -- ordinary objects ----------------------------------------------------------------------------


def build_book(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(0.16, 0.22), rng.uniform(0.22, 0.28), rng.uniform(0.03, 0.06)
    c0 = rand_color(rng, (0.3, 0.85), (0.25, 0.85))
    c1 = rand_color(rng, (0.1, 0.6), (0.7, 0.95))
    t = tex(rng, "book", [c0, c1], d, band=rng.uniform(-0.05, 0.06))
    return Shape([box((0, 0, h / 2), (w / 2, d / 2, h / 2), t, edge=0.2)], (w / 2, d / 2), h)


def build_cup(rng: np.random.Generator) -> Shape:
    r, h = rng.uniform(0.045, 0.055), rng.uniform(0.1, 0.13)
    t = patterned(rng)
    return Shape(
        [
            cyl((0, 0, h / 2), r, h / 2, t),
            box((r + 0.012, 0, h * 0.55), (0.014, 0.006, h * 0.28), t, edge=0.0),
        ],
        (r + 0.026, r),
        h,
    )


def build_bottle(rng: np.random.Generator) -> Shape:
    r, h = rng.uniform(0.038, 0.048), rng.uniform(0.22, 0.28)
    glass = tex(rng, "plain", [rand_color(rng, (0.4, 0.9), (0.2, 0.6))], 0.03)
    label = tex(
        rng, "stripes", [rand_color(rng, (0.1, 0.5), (0.8, 1.0)), rand_color(rng)], 0.02, axis=2
    )
    cap = tex(rng, "plain", [rand_color(rng, (0.5, 1.0), (0.4, 0.9))], 0.02)
    body_h = h * 0.68
    parts = [
        cyl((0, 0, body_h / 2), r, body_h / 2, glass),
        cyl((0, 0, body_h * 0.5), r + 0.001, body_h * 0.22, label),
        cyl((0, 0, body_h + (h - body_h) / 2), r * 0.38, (h - body_h) / 2, glass),
        cyl((0, 0, h + 0.01), r * 0.42, 0.01, cap),
    ]
    return Shape(parts, (r, r), h + 0.02)


def build_bowl(rng: np.random.Generator) -> Shape:
    r, h = rng.uniform(0.09, 0.12), rng.uniform(0.06, 0.08)
    t = patterned(rng)
    parts = [cyl((0, 0, 0.006), r * 0.55, 0.006, t), sph((0, 0, h), (r, r, h - 0.01), t)]
    return Shape(parts, (r, r), h)


def build_laptop(rng: np.random.Generator) -> Shape:
    w, d = rng.uniform(0.3, 0.36), rng.uniform(0.21, 0.25)
    body_c = [rng.uniform(0.15, 0.7)] * 3
    scr = tex(
        rng,
        "screen",
        [body_c, rand_color(rng, (0.4, 0.8), (0.3, 0.7)), rand_color(rng, (0.4, 0.8), (0.5, 0.9))],
        w / 2,
    )
    keys = tex(
        rng,
        "tiles",
        [np.array(body_c) * 0.4, np.array(body_c) * 0.5, np.array(body_c) * 0.9],
        0.018,
    )
    th = 0.012
    a = np.deg2rad(rng.uniform(100, 115)) - np.pi / 2  # tilt back from vertical
    R = rot_x(-a)
    sh = d * 0.95
    c_screen = np.array([0.0, d / 2, th]) + R @ np.array([0.0, 0.004, sh / 2])
    parts = [
        box((0, 0, th / 2), (w / 2, d / 2, th / 2), scr, edge=0.2),
        box((0, -0.01, th + 0.0005), (w / 2 - 0.02, d / 2 - 0.05, 0.001), keys, edge=0.0),
        box(c_screen, (w / 2, 0.004, sh / 2), scr, rot=R, edge=0.2),
    ]
    back = d / 2 + np.sin(a) * sh + 0.01
    return Shape(parts, (w / 2, max(d / 2, back)), th + np.cos(a) * sh)


def build_pillow(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(0.36, 0.48), rng.uniform(0.3, 0.4), rng.uniform(0.1, 0.14)
    t = fabric(rng) if rng.random() < 0.5 else patterned(rng, (0.55, 0.95))
    return Shape([sph((0, 0, h / 2), (w / 2, d / 2, h / 2), t)], (w / 2, d / 2), h)


def build_plant(rng: np.random.Generator) -> Shape:
    r, ph = rng.uniform(0.06, 0.09), rng.uniform(0.1, 0.15)
    pot = tex(
        rng, "plain", [rng.choice([[0.72, 0.38, 0.22], [0.9, 0.9, 0.88], [0.25, 0.3, 0.35]])], 0.03
    )
    soil = tex(rng, "plain", [[0.22, 0.15, 0.1]], 0.01)
    leaves = tex(
        rng,
        "leaves",
        [hsv(rng.uniform(0.22, 0.36), 0.7, 0.6), hsv(rng.uniform(0.22, 0.36), 0.8, 0.25)],
        rng.uniform(0.015, 0.03),
    )
    fr = rng.uniform(0.1, 0.15)
    parts = [
        cyl((0, 0, ph / 2), r, ph / 2, pot),
        cyl((0, 0, ph), r * 0.92, 0.004, soil),
        sph((0, 0, ph + fr * 0.9), (fr, fr, fr * 1.1), leaves),
    ]
    if rng.random() < 0.6:
        parts.append(
            sph((fr * 0.4, -fr * 0.3, ph + fr * 1.8), (fr * 0.6, fr * 0.6, fr * 0.7), leaves)
        )
    return Shape(parts, (max(r, fr), max(r, fr)), ph + fr * 2.4)


def build_box(rng: np.random.Generator) -> Shape:
    w, d, h = rng.uniform(0.15, 0.32), rng.uniform(0.15, 0.28), rng.uniform(0.1, 0.25)
    if rng.random() < 0.5:
        t = tex(rng, "cardboard", [[0.66, 0.5, 0.32], [0.75, 0.7, 0.55]], w)
    else:
        t = patterned(rng)
    return Shape([box((0, 0, h / 2), (w / 2, d / 2, h / 2), t, edge=0.3)], (w / 2, d / 2), h)


def build_vase(rng: np.random.Generator) -> Shape:
    r, h = rng.uniform(0.055, 0.08), rng.uniform(0.22, 0.32)
    t = patterned(rng)
    parts = [
        cyl((0, 0, h * 0.2), r * 0.8, h * 0.2, t),
        sph((0, 0, h * 0.45), (r * 1.3, r * 1.3, h * 0.28), t),
        cyl((0, 0, h * 0.8), r * 0.55, h * 0.2, t),
    ]
    return Shape(parts, (r * 1.3, r * 1.3), h)


BUILDERS: dict[str, Callable[[np.random.Generator], Shape]] = {
    "table": build_table,
    "desk": build_desk,
    "cabinet": build_cabinet,
    "sofa": build_sofa,
    "bed": build_bed,
    "shelf": build_shelf,
    "counter": build_counter,
    "picture": build_picture,
    "window": build_window,
    "door": build_door,
    "stool": build_stool,
    "floor lamp": build_floor_lamp,
    "book": build_book,
    "cup": build_cup,
    "bottle": build_bottle,
    "bowl": build_bowl,
    "laptop": build_laptop,
    "pillow": build_pillow,
    "plant": build_plant,
    "box": build_box,
    "vase": build_vase,
}


def category_of(label: str) -> str:
    if label in ASSET_LABELS:
        return "Asset"
    if label in ORDINARY_LABELS:
        return "Ordinary"
    return "Standalone"
