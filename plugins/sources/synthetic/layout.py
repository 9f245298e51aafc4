"""Scene layout: a furnished box room from a preset and a seed.

Placement works on axis-aligned bounding boxes: nothing may overlap anything else (a small object
may overlap only the asset it stands on), a clearance zone in front of the door stays free, and
furniture stands against the walls with a table in the middle, so that the camera loop
(trajectory) runs through free space above the furniture.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from gsg_plugins.sources.synthetic.objects import (
    ASSET_LABELS,
    BUILDERS,
    ORDINARY_LABELS,
    SOFT_OK,
    WOODS,
    Shape,
    Surface,
    box,
    category_of,
    cyl,
    hsv,
    rand_color,
    rot_z,
    tex,
)
from gsg_plugins.sources.synthetic.raycast import FloorShadow, Lighting, Primitive, Room

WALL_YAW = {0: np.pi, 1: -np.pi / 2, 2: 0.0, 3: np.pi / 2}
"""Yaw that turns an object's back (local +y) to wall 0 (y-), 1 (x+), 2 (y+), 3 (x-)."""

_WALL_MOUNTED = ("picture", "window", "door")


@dataclass(frozen=True)
class Preset:
    room: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    """Ranges of the room's x, y, z size, metres."""
    wall_assets: tuple[int, int]
    center_tables: int
    windows: tuple[int, int]
    pictures: tuple[int, int]
    stools: tuple[int, int]
    lamps: tuple[int, int]
    ordinary: tuple[int, int]
    max_large: int
    """Most assets + standalone objects (the issue's 8-15 for medium)."""
    beds: bool = True


PRESETS = {
    "small": Preset(
        ((3.8, 4.3), (3.3, 3.7), (2.5, 2.7)),
        (3, 4),
        1,
        (1, 1),
        (1, 2),
        (0, 1),
        (0, 1),
        (6, 10),
        10,
        beds=False,
    ),
    "medium": Preset(
        ((4.7, 5.3), (3.8, 4.3), (2.5, 2.8)),
        (5, 6),
        1,
        (1, 2),
        (1, 3),
        (0, 1),
        (1, 1),
        (14, 20),
        15,
    ),
    "large": Preset(
        ((6.4, 7.4), (5.0, 5.8), (2.6, 3.0)),
        (8, 10),
        2,
        (2, 3),
        (2, 4),
        (1, 2),
        (1, 2),
        (26, 34),
        24,
    ),
}


@dataclass
class SynthObject:
    """An object placed in the scene: a shape and a pose (yaw about z, position of its origin)."""

    id: int
    label: str
    shape: Shape
    position: np.ndarray
    """[3] world position of the object frame's origin (bottom centre)."""
    yaw: float
    parent: int | None = None
    """Id of the asset it stands on, or None."""
    wall: int | None = None
    """Wall it stands against or hangs on."""

    @property
    def category(self) -> str:
        return category_of(self.label)

    def primitives(self) -> list[Primitive]:
        Rz = rot_z(self.yaw)
        return [
            Primitive(
                p.shape,
                Rz @ p.rot,
                self.position + Rz @ p.center,
                p.half,
                self.id,
                p.texture,
                p.edge_dark,
            )
            for p in self.shape.parts
        ]

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        prims = self.primitives()
        return (np.min([p.bbox_min for p in prims], 0), np.max([p.bbox_max for p in prims], 0))

    def to_world(self, local: np.ndarray) -> np.ndarray:
        return self.position + rot_z(self.yaw) @ np.asarray(local, dtype=np.float64)


@dataclass
class Scene:
    """A room, the room's own fixtures (id 0), lights and the objects."""

    room: Room
    fixtures: list[Primitive]
    lighting: Lighting
    objects: dict[int, SynthObject] = field(default_factory=dict)
    keep_out: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    """Boxes nothing may be placed in (the door's swing)."""

    def next_id(self) -> int:
        return max(self.objects, default=0) + 1

    def primitives(self) -> list[Primitive]:
        out = list(self.fixtures)
        for o in self.objects.values():
            out.extend(o.primitives())
        return out

    def children(self, oid: int) -> list[SynthObject]:
        return [o for o in self.objects.values() if o.parent == oid]

    def lit_room(self) -> Room:
        """The room with contact shadows of everything that stands on the floor."""
        shadows = []
        for o in self.objects.values():
            if o.parent is None and o.label not in _WALL_MOUNTED:
                hx, hy = o.shape.half_xy
                s = 0.5 if o.category == "Asset" else 0.3
                shadows.append(FloorShadow(o.position[:2].copy(), np.array([hx, hy]), o.yaw, s))
        room = copy.copy(self.room)
        room.shadows = shadows
        return room

    def copy(self) -> Scene:
        return Scene(
            self.room,
            list(self.fixtures),
            self.lighting,
            {k: copy.deepcopy(v) for k, v in self.objects.items()},
            list(self.keep_out),
        )


# -- overlap tests ------------------------------------------------------------------------------


def _overlap(
    a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], margin: float
) -> bool:
    return bool(np.all(a[0] < b[1] + margin) and np.all(b[0] < a[1] + margin))


def fits(
    scene: Scene, obj: SynthObject, ignore: set[int] = frozenset(), margin: float = 0.04
) -> bool:
    """Inside the room and clear of every object (but those in ``ignore``) and keep-out box."""
    lo, hi = obj.bbox()
    rlo, rhi = scene.room.lo, scene.room.hi
    if np.any(lo[:2] < rlo[:2] - 1e-6) or np.any(hi[:2] > rhi[:2] + 1e-6) or hi[2] > rhi[2] - 0.05:
        return False
    for o in scene.objects.values():
        if o.id in ignore or o.id == obj.id:
            continue
        if o.id == obj.parent or o.parent == obj.id:
            continue
        if _overlap((lo, hi), o.bbox(), margin):
            return False
    if obj.parent is None:
        return not any(_overlap((lo, hi), k, 0.0) for k in scene.keep_out)
    return True


# -- placement ----------------------------------------------------------------------------------


def wall_pose(
    room: Room, wall: int, a: float, depth_half: float, gap: float = 0.02
) -> tuple[np.ndarray, float]:
    """Position (z = 0) and yaw of an object with its back against ``wall`` at offset ``a``."""
    yaw = WALL_YAW[wall]
    out = np.array([-np.sin(yaw), np.cos(yaw)])  # the wall's outward normal
    along = np.array([np.cos(yaw), np.sin(yaw)])
    half_perp = room.size[1] / 2 if wall in (0, 2) else room.size[0] / 2
    xy = along * a + out * (half_perp - gap - depth_half)
    return np.array([xy[0], xy[1], 0.0]), yaw


def wall_length(room: Room, wall: int) -> float:
    return float(room.size[0] if wall in (0, 2) else room.size[1])


def place_on_wall(
    scene: Scene,
    rng: np.random.Generator,
    obj: SynthObject,
    z: float = 0.0,
    walls: tuple[int, ...] = (0, 1, 2, 3),
    tries: int = 40,
    gap: float = 0.02,
) -> bool:
    """Try random spots along ``walls``; on success the object keeps the pose and True is returned."""
    hx, hy = obj.shape.half_xy
    for _ in range(tries):
        wall = int(rng.choice(walls))
        L = wall_length(scene.room, wall)
        if 2 * hx + 0.1 > L:
            continue
        a = rng.uniform(-L / 2 + hx + 0.05, L / 2 - hx - 0.05)
        pos, yaw = wall_pose(scene.room, wall, a, hy, gap)
        pos[2] = z
        obj.position, obj.yaw, obj.wall = pos, yaw, wall
        if fits(scene, obj):
            return True
    return False


def support_surfaces(obj: SynthObject) -> list[Surface]:
    return obj.shape.surfaces


def place_on_asset(
    scene: Scene,
    rng: np.random.Generator,
    obj: SynthObject,
    parents: list[SynthObject],
    tries: int = 30,
    ignore: set[int] = frozenset(),
) -> bool:
    """Put ``obj`` at a free random spot of one of the parents' surfaces (weighted by area)."""
    cands = [
        (p, s)
        for p in parents
        for s in p.shape.surfaces
        if (not s.soft or obj.label in SOFT_OK) and (s.soft or obj.label != "pillow")
    ]
    if not cands:
        return False
    w = np.array([s.area for _, s in cands])
    w = w / w.sum()
    hx, hy = obj.shape.half_xy
    for _ in range(tries):
        p, s = cands[int(rng.choice(len(cands), p=w))]
        lyaw = rng.uniform(-0.35, 0.35) if obj.label == "pillow" else rng.uniform(-np.pi, np.pi)
        c, sn = abs(np.cos(lyaw)), abs(np.sin(lyaw))
        ex, ey = c * hx + sn * hy, sn * hx + c * hy  # footprint extent in the parent frame
        if s.x1 - s.x0 < 2 * ex + 0.02 or s.y1 - s.y0 < 2 * ey + 0.02:
            continue
        x = rng.uniform(s.x0 + ex + 0.01, s.x1 - ex - 0.01)
        y = rng.uniform(s.y0 + ey + 0.01, s.y1 - ey - 0.01)
        obj.position = p.to_world([x, y, s.z])
        obj.yaw = float(p.yaw + lyaw)
        obj.parent, obj.wall = p.id, None
        ok = fits(scene, obj, ignore, margin=0.02)
        if ok:
            for sib in scene.children(p.id):
                if (
                    sib.id != obj.id
                    and sib.id not in ignore
                    and _overlap(obj.bbox(), sib.bbox(), 0.02)
                ):
                    ok = False
                    break
        if ok:
            return True
    obj.parent = None
    return False


# -- the room -----------------------------------------------------------------------------------


def _room(rng: np.random.Generator, preset: Preset) -> tuple[Room, list[Primitive], Lighting]:
    size = np.array(
        [rng.uniform(*preset.room[0]), rng.uniform(*preset.room[1]), rng.uniform(*preset.room[2])]
    )
    if rng.random() < 0.6:
        a, b = WOODS[int(rng.integers(len(WOODS)))]
        floor = tex(rng, "planks", [a, b], rng.uniform(0.12, 0.2), length=rng.uniform(0.9, 1.5))
    else:
        c0 = rand_color(rng, (0.0, 0.25), (0.55, 0.9))
        floor = tex(
            rng,
            "tiles",
            [c0, c0 * rng.uniform(0.75, 0.9), [0.35, 0.34, 0.32]],
            rng.uniform(0.3, 0.5),
        )
    wall_c = hsv(rng.random(), rng.uniform(0.05, 0.3), rng.uniform(0.75, 0.92))
    walls = [tex(rng, "plain", [wall_c], rng.uniform(0.25, 0.4)) for _ in range(4)]
    accent = int(rng.integers(4))
    if rng.random() < 0.5:
        walls[accent] = tex(
            rng,
            "stripes",
            [wall_c, wall_c * 0.85, hsv(rng.random(), 0.3, 0.8)],
            rng.uniform(0.06, 0.15),
            axis=1 if accent < 2 else 0,
        )
    else:
        walls[accent] = tex(
            rng, "plain", [hsv(rng.random(), rng.uniform(0.2, 0.5), rng.uniform(0.5, 0.8))], 0.3
        )
    ceiling = tex(rng, "plain", [[0.93, 0.93, 0.91]], 0.4)
    room = Room(size, [*walls, floor, ceiling])
    lo, hi = room.lo, room.hi
    base_t = tex(rng, "plain", [[0.95, 0.95, 0.93]] if rng.random() < 0.6 else [WOODS[0][1]], 0.05)
    fixtures = []
    bh, bd = 0.08, 0.012
    I3 = np.eye(3)
    fixtures.append(
        Primitive(0, I3, [0, lo[1] + bd, bh / 2], [size[0] / 2, bd, bh / 2], 0, base_t, 0.3)
    )
    fixtures.append(
        Primitive(0, I3, [0, hi[1] - bd, bh / 2], [size[0] / 2, bd, bh / 2], 0, base_t, 0.3)
    )
    fixtures.append(
        Primitive(
            0, I3, [lo[0] + bd, 0, bh / 2], [bd, size[1] / 2 - 2 * bd, bh / 2], 0, base_t, 0.3
        )
    )
    fixtures.append(
        Primitive(
            0, I3, [hi[0] - bd, 0, bh / 2], [bd, size[1] / 2 - 2 * bd, bh / 2], 0, base_t, 0.3
        )
    )
    rug_c = [rand_color(rng, (0.3, 0.7), (0.3, 0.7)) for _ in range(3)]
    rug_t = tex(
        rng, "stripes" if rng.random() < 0.5 else "tiles", rug_c, rng.uniform(0.12, 0.25), axis=0
    )
    rug = box(
        (0, 0, 0.004), (min(1.3, size[0] * 0.3), min(0.95, size[1] * 0.25), 0.004), rug_t, edge=0.0
    )
    fixtures.append(Primitive(0, I3, rug.center, rug.half, 0, rug.texture, 0.0))
    lamp_t = tex(rng, "plain", [[0.98, 0.97, 0.9]], 0.05)
    n_lights = 1 if size[0] < 6 else 2
    points = []
    for i in range(n_lights):
        x = 0.0 if n_lights == 1 else (i - 0.5) * size[0] * 0.45
        fx = cyl((x, 0, hi[2] - 0.04), 0.22, 0.04, lamp_t)
        fixtures.append(Primitive(1, I3, fx.center, fx.half, 0, lamp_t, 0.0))
        points.append((np.array([x, 0.0, hi[2] - 0.25]), 2.4 / n_lights))
    sun = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), -0.8])
    return room, fixtures, Lighting(sun_dir=sun, points=points)


def _new(scene: Scene, rng: np.random.Generator, label: str) -> SynthObject:
    return SynthObject(scene.next_id(), label, BUILDERS[label](rng), np.zeros(3), 0.0)


def _add(scene: Scene, obj: SynthObject) -> None:
    scene.objects[obj.id] = obj


def new_ordinary(scene: Scene, rng: np.random.Generator, label: str | None = None) -> SynthObject:
    """A fresh small object (not yet placed) with the next free id."""
    weights = {
        "book": 1.4,
        "cup": 1.2,
        "bottle": 1.0,
        "bowl": 1.0,
        "laptop": 0.6,
        "pillow": 0.8,
        "plant": 0.9,
        "box": 0.9,
        "vase": 0.9,
    }
    if label is None:
        labels = list(ORDINARY_LABELS)
        w = np.array([weights[x] for x in labels])
        label = labels[int(rng.choice(len(labels), p=w / w.sum()))]
    return _new(scene, rng, label)


def build_scene(preset_name: str, seed: int) -> Scene:
    """The furnished room of ``preset_name`` ("small", "medium", "large") for ``seed``."""
    preset = PRESETS[preset_name]
    rng = np.random.default_rng([seed, 101])
    room, fixtures, lighting = _room(rng, preset)
    scene = Scene(room, fixtures, lighting)
    budget = preset.max_large

    # door, with a swing zone kept free
    door = _new(scene, rng, "door")
    if place_on_wall(scene, rng, door, gap=0.0):
        _add(scene, door)
        lo, hi = door.bbox()
        out = np.array([-np.sin(door.yaw), np.cos(door.yaw), 0.0])
        zone_lo = np.minimum(lo, lo - out * 1.0)
        zone_hi = np.maximum(hi, hi - out * 1.0)
        scene.keep_out.append(
            (np.array([zone_lo[0], zone_lo[1], 0.0]), np.array([zone_hi[0], zone_hi[1], 2.2]))
        )
        budget -= 1
    for _ in range(int(rng.integers(preset.windows[0], preset.windows[1] + 1))):
        win = _new(scene, rng, "window")
        if place_on_wall(scene, rng, win, z=rng.uniform(0.95, 1.1), gap=0.0):
            _add(scene, win)
            budget -= 1

    # furniture against the walls, big pieces first, and tables in the middle
    pool = ["sofa", "cabinet", "shelf", "desk", "counter", "cabinet", "shelf", "table", "desk"]
    if preset.beds:
        pool.insert(int(rng.integers(0, 3)), "bed")
    order = [pool[i] for i in rng.permutation(len(pool))]
    n_wall = int(rng.integers(preset.wall_assets[0], preset.wall_assets[1] + 1))
    for i in range(preset.center_tables):
        t = _new(scene, rng, "table")
        t.yaw = 0.0 if room.size[0] >= room.size[1] else np.pi / 2
        for _ in range(20):
            if preset.center_tables == 1:
                xy = rng.uniform(-0.15, 0.15, 2)
            else:
                xy = np.array([(i - 0.5) * room.size[0] * 0.4, 0.0]) + rng.uniform(-0.15, 0.15, 2)
            t.position = np.array([xy[0], xy[1], 0.0])
            if fits(scene, t, margin=0.3):
                _add(scene, t)
                budget -= 1
                tlo, thi = t.bbox()
                # a free aisle around the table for the camera and for chairs that aren't there
                scene.keep_out.append(
                    (tlo - [0.4, 0.4, 0.0], np.array([thi[0] + 0.4, thi[1] + 0.4, 0.8]))
                )
                break
    big = {"bed": 0, "sofa": 1, "counter": 2}
    labels = sorted(order[: n_wall + 3], key=lambda x: big.get(x, 9))
    placed = 0
    for label in labels:
        if placed >= n_wall or budget <= 2:
            break
        obj = _new(scene, rng, label)
        if place_on_wall(scene, rng, obj):
            _add(scene, obj)
            placed += 1
            budget -= 1

    # standalone floor objects: lamps in corners, stools anywhere free
    lo, hi = room.lo, room.hi
    for _ in range(int(rng.integers(preset.lamps[0], preset.lamps[1] + 1))):
        if budget <= 1:
            break
        lamp = _new(scene, rng, "floor lamp")
        for c in rng.permutation(4):
            x = lo[0] + 0.3 if c % 2 == 0 else hi[0] - 0.3
            y = lo[1] + 0.3 if c // 2 == 0 else hi[1] - 0.3
            lamp.position = np.array([x, y, 0.0])
            if fits(scene, lamp):
                _add(scene, lamp)
                budget -= 1
                break
    for _ in range(int(rng.integers(preset.stools[0], preset.stools[1] + 1))):
        if budget <= 1:
            break
        stool = _new(scene, rng, "stool")
        for _ in range(40):
            stool.position = np.array(
                [rng.uniform(lo[0] + 0.3, hi[0] - 0.3), rng.uniform(lo[1] + 0.3, hi[1] - 0.3), 0.0]
            )
            if fits(scene, stool, margin=0.15):
                _add(scene, stool)
                budget -= 1
                break
    for _ in range(int(rng.integers(preset.pictures[0], preset.pictures[1] + 1))):
        if budget <= 0:
            break
        pic = _new(scene, rng, "picture")
        if place_on_wall(scene, rng, pic, z=rng.uniform(1.35, 1.5), gap=0.0):
            _add(scene, pic)
            budget -= 1

    # small objects on the assets
    assets = [o for o in scene.objects.values() if o.label in ASSET_LABELS]
    n_ord = int(rng.integers(preset.ordinary[0], preset.ordinary[1] + 1))
    tries = 0
    while (
        sum(o.category == "Ordinary" for o in scene.objects.values()) < n_ord and tries < 4 * n_ord
    ):
        tries += 1
        obj = new_ordinary(scene, rng)
        if place_on_asset(scene, rng, obj, assets):
            _add(scene, obj)
    return scene
