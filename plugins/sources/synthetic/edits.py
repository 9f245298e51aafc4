"""Scripted edits of a synthetic scene: objects disappear, move, appear; assets move with their
contents. The result is the same room ("after") and the list of true changes.

Each object takes part in at most one edit. Edits are applied in the order: assets moved (each one
and every object on it is one ``relocate`` change), objects removed, objects relocated (to another
asset when there is room, else elsewhere on the same one, at least 0.3 m away), objects added (ids
above every id the scene ever had, so an id is never reused).

An added object is never of the same material as an object removed or relocated by the same
edit (same label and the same texture kinds and colours on every part, e.g. two cardboard boxes,
which differ only in noise seed and size): the issue's rule reports a disappearance and an
appearance that look alike as one "moved" event, so the truth of such a pair would be undecidable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsg_core.ground_truth import SceneChange
from gsg_plugins.sources.synthetic.layout import (
    Scene,
    SynthObject,
    fits,
    new_ordinary,
    place_on_asset,
    wall_length,
    wall_pose,
)
from gsg_plugins.sources.synthetic.objects import ASSET_LABELS

MIN_RELOCATION = 0.3
"""Metres an object's centre must move for a relocation to count."""
MIN_ASSET_MOVE = 0.5


@dataclass(frozen=True)
class EditSpec:
    disappear: int = 0
    relocate: int = 0
    appear: int = 0
    move_assets: int = 0
    seed: int = 0


def same_material(a: SynthObject, b: SynthObject) -> bool:
    """Same label and, part for part, the same texture kind and colours (only noise seeds and
    sizes differ): two such objects cannot be told apart by their looks."""
    if a.label != b.label or len(a.shape.parts) != len(b.shape.parts):
        return False
    return all(
        p.texture.kind == q.texture.kind
        and p.texture.colors.shape == q.texture.colors.shape
        and np.array_equal(p.texture.colors, q.texture.colors)
        for p, q in zip(a.shape.parts, b.shape.parts, strict=True)
    )


def center_of(o: SynthObject) -> np.ndarray:
    lo, hi = o.bbox()
    return (lo + hi) / 2


def _move_rigid(o: SynthObject, pivot: np.ndarray, dyaw: float, new_pivot: np.ndarray) -> None:
    """Rotate ``o`` by dyaw about ``pivot`` (z axis) and translate the pivot to ``new_pivot``."""
    c, s = np.cos(dyaw), np.sin(dyaw)
    rel = o.position - pivot
    o.position = new_pivot + np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1], rel[2]])
    o.yaw = float(o.yaw + dyaw)


def _move_asset(
    scene: Scene, rng: np.random.Generator, asset: SynthObject, tries: int = 80
) -> bool:
    kids = scene.children(asset.id)
    saved = [(o, o.position.copy(), o.yaw, o.wall) for o in [asset, *kids]]
    c0 = center_of(asset)
    hx, hy = asset.shape.half_xy
    for _ in range(tries):
        wall = int(rng.integers(4))
        L = wall_length(scene.room, wall)
        if 2 * hx + 0.1 > L:
            continue
        a = rng.uniform(-L / 2 + hx + 0.05, L / 2 - hx - 0.05)
        pos, yaw = wall_pose(scene.room, wall, a, hy)
        pivot, dyaw = saved[0][1], yaw - saved[0][2]
        for o, p, y, w in saved:
            o.position, o.yaw, o.wall = p.copy(), y, w
        for o in [asset, *kids]:
            _move_rigid(o, pivot, dyaw, pos)
        asset.wall = wall
        if np.linalg.norm(center_of(asset) - c0) < MIN_ASSET_MOVE:
            continue
        group = {asset.id, *(k.id for k in kids)}
        if fits(scene, asset, ignore=group) and all(
            fits(scene, k, ignore=group, margin=0.02) for k in kids
        ):
            return True
    for o, p, y, w in saved:
        o.position, o.yaw, o.wall = p, y, w
    return False


def apply_edits(before: Scene, spec: EditSpec) -> tuple[Scene, list[SceneChange]]:
    """The edited copy of ``before`` and the true changes (``before`` is not modified)."""
    scene = before.copy()
    rng = np.random.default_rng([spec.seed, 202])
    changes: list[SceneChange] = []
    touched: set[int] = set()
    next_id = max(before.objects, default=0) + 1

    movable = [o for o in scene.objects.values() if o.label in ASSET_LABELS and o.wall is not None]
    moved = 0
    for i in rng.permutation(len(movable)):
        if moved >= spec.move_assets:
            break
        asset = movable[int(i)]
        kids = scene.children(asset.id)
        old = {o.id: center_of(o) for o in [asset, *kids]}
        if _move_asset(scene, rng, asset):
            moved += 1
            for o in [asset, *kids]:
                changes.append(SceneChange("relocate", o.id, o.label, old[o.id], center_of(o)))
                touched.add(o.id)

    def free_ordinary() -> list[SynthObject]:
        return [
            o for o in scene.objects.values() if o.category == "Ordinary" and o.id not in touched
        ]

    cands = free_ordinary()
    for i in rng.permutation(len(cands))[: spec.disappear]:
        o = cands[int(i)]
        changes.append(SceneChange("disappear", o.id, o.label, center_of(o), None))
        touched.add(o.id)
        del scene.objects[o.id]

    assets = [o for o in scene.objects.values() if o.label in ASSET_LABELS]
    cands = free_ordinary()
    done = 0
    for i in rng.permutation(len(cands)):
        if done >= spec.relocate:
            break
        o = cands[int(i)]
        c0, saved = center_of(o), (o.position.copy(), o.yaw, o.parent)
        others = [a for a in assets if a.id != o.parent]
        same = [a for a in assets if a.id == o.parent]
        ok = False
        for group in [others, same] if rng.random() < 0.8 else [same, others]:
            for _ in range(6):
                if group and place_on_asset(scene, rng, o, group, tries=20):
                    if np.linalg.norm(center_of(o) - c0) >= MIN_RELOCATION:
                        ok = True
                        break
            if ok:
                break
        if ok:
            changes.append(SceneChange("relocate", o.id, o.label, c0, center_of(o)))
            touched.add(o.id)
            done += 1
        else:
            o.position, o.yaw, o.parent = saved

    edited = [before.objects[c.object_id] for c in changes]
    added = 0
    for _ in range(spec.appear * 10):
        if added >= spec.appear:
            break
        o = new_ordinary(scene, rng)
        o.id = next_id
        if any(same_material(o, e) for e in edited):
            continue
        if place_on_asset(scene, rng, o, assets):
            scene.objects[o.id] = o
            changes.append(SceneChange("appear", o.id, o.label, None, center_of(o)))
            next_id += 1
            added += 1
    return scene, changes
