"""3D-2D association: this frame's detections against the map's objects rendered into the view.

Pure functions on numpy arrays. The DynamicGSG rule:

- an object j is visible when it owns more than ``visible_pixels`` (delta_pix = 200) pixels of the
  rendered object-id image;
- for detection i and visible object j: s_geo = IoU(mask_i, {pixels whose rendered id is j}),
  s_sem = (f_i . f_j) / 2 + 1/2 on L2-normalised features, s = w_g s_geo + (1 - w_g) s_sem;
- greedy assignment: the (i, j) pair with the highest s is matched, both leave the pool, repeat
  while the best remaining s >= delta_sim = 0.55; every detection left unmatched starts a new
  object. So one object takes at most one detection per frame, and a detection whose best object
  was taken by a better detection may still match its second best if that scores >= delta_sim.

A missing or zero feature counts as the zero vector (s_sem = 1/2): association then rests on the
mask overlap alone, which needs IoU >= (delta_sim - (1 - w_g)/2) / w_g (0.6 with the defaults).

Extension pass (gsg, not in the paper; ``extend_overlap`` > 0), after the paper's pass and under
the same rule that an object takes at most one detection per frame: a detection left unmatched
may join an object j that no detection of this frame has taken (any rendered size) when their
pixels overlap by |mask ∩ R_j| / min(|mask|, |R_j|) >= extend_overlap and s_sem >=
``extend_sim``. The candidate pairs are assigned greedily and one-to-one by overlap (ties to the
lower detection index, then the lower id). This is the object seen again with parts the map does
not have yet: at the image border, or first seen small, its rendered area is below delta_pix or
its IoU with the now larger mask is low, and the paper's rule would start a duplicate object.
A second detection over an object already taken (one object detected in two pieces) starts a
new object, which the mapper drops when it adds no new geometry. Neighbouring objects with the
same label (two pillows side by side) share only boundary pixels and stay apart.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from gsg_core.errors import ShapeError


@dataclass
class Association:
    """The result for one frame (detections by their index in the input list)."""

    matches: dict[int, int] = field(default_factory=dict)
    """Detection index -> object id it was fused into."""
    new: list[int] = field(default_factory=list)
    """Detection indices that start new objects (ascending)."""
    visible_ids: list[int] = field(default_factory=list)
    """Objects visible in the view (owning > delta_pix rendered pixels), ascending."""
    scores: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """[n_detections, n_visible] combined score s."""
    s_geo: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """[n_detections, n_visible] mask IoU."""
    s_sem: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """[n_detections, n_visible] feature similarity mapped to [0, 1]."""
    extended: list[int] = field(default_factory=list)
    """Detection indices matched by the extension pass (also in ``matches``)."""


def visible_objects(
    object_id_image: np.ndarray, visible_pixels: int
) -> tuple[np.ndarray, np.ndarray]:
    """(ids [K], pixel counts [K]) of objects (id >= 1) owning more than ``visible_pixels`` pixels
    of the rendered ``object_id_image`` [H,W] (-1 = empty, 0 = background)."""
    ids, counts = np.unique(object_id_image[object_id_image > 0], return_counts=True)
    keep = counts > visible_pixels
    return ids[keep].astype(np.int64), counts[keep].astype(np.int64)


def _normalise(f: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(f, axis=-1, keepdims=True)
    return np.where(n > 0, f / np.where(n > 0, n, 1.0), 0.0)


def association_scores(
    masks: np.ndarray,
    det_features: np.ndarray,
    object_id_image: np.ndarray,
    object_ids: np.ndarray,
    object_features: np.ndarray,
    w_geo: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s_geo, s_sem, s), each [n_det, K].

    masks [n_det,H,W] bool; det_features [n_det,D]; object_id_image [H,W] int; object_ids [K];
    object_features [K,D] (rows in the order of ``object_ids``).
    """
    n, k = len(masks), len(object_ids)
    if masks.ndim != 3 or (n and masks.shape[1:] != object_id_image.shape):
        raise ShapeError(f"masks {masks.shape} do not match the id image {object_id_image.shape}")
    if det_features.shape[0] != n or object_features.shape[0] != k:
        raise ShapeError(f"features: {det_features.shape} for {n} detections, "
                         f"{object_features.shape} for {k} objects")  # fmt: skip
    if n == 0 or k == 0:
        z = np.zeros((n, k))
        return z, z.copy(), z.copy()
    # column of each pixel's rendered object among the visible ones, k = none of them
    col = np.full(object_id_image.shape, k, dtype=np.int64)
    for c, oid in enumerate(object_ids):
        col[object_id_image == oid] = c
    obj_area = np.bincount(col.ravel(), minlength=k + 1)[:k]
    inter = np.stack([np.bincount(col[m], minlength=k + 1)[:k] for m in masks])  # [n,k]
    det_area = masks.reshape(n, -1).sum(1)[:, None]
    union = det_area + obj_area[None, :] - inter
    s_geo = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    if det_features.shape[1] != object_features.shape[1]:
        raise ShapeError(f"detection features have {det_features.shape[1]} dims, "
                         f"object features {object_features.shape[1]}")  # fmt: skip
    s_sem = (_normalise(det_features) @ _normalise(object_features).T) / 2 + 0.5
    return s_geo, s_sem, w_geo * s_geo + (1.0 - w_geo) * s_sem


def greedy_pairs(candidates: Iterable[tuple[float, int, int]],
                 threshold: float) -> list[tuple[int, int]]:  # fmt: skip
    """One-to-one greedy matching of (score, row, col) candidates: repeatedly take the highest
    pair whose score is >= ``threshold`` and whose row and column are both still free. Returns
    (row, col) pairs; ties go to the lower row, then column."""
    pairs: list[tuple[int, int]] = []
    used_r, used_c = set(), set()
    for s, i, j in sorted(candidates, key=lambda t: (-t[0], t[1], t[2])):
        if s < threshold:
            break
        if i in used_r or j in used_c:
            continue
        pairs.append((i, j))
        used_r.add(i)
        used_c.add(j)
    return pairs


def greedy_assign(scores: np.ndarray, threshold: float) -> list[tuple[int, int]]:
    """:func:`greedy_pairs` on [n, k] ``scores`` (row = detection, column = object index)."""
    return greedy_pairs(((float(scores[i, j]), i, j) for i in range(scores.shape[0])
                         for j in range(scores.shape[1])), threshold)  # fmt: skip


def associate(
    masks: np.ndarray,
    det_features: np.ndarray,
    object_id_image: np.ndarray,
    object_features: dict[int, np.ndarray],
    *,
    visible_pixels: int = 200,
    sim_threshold: float = 0.55,
    w_geo: float = 0.5,
    extend_overlap: float = 0.0,
    extend_sim: float = 0.9,
) -> Association:
    """Match detections (masks [n,H,W] bool, features [n,D]) to the map's objects.

    object_id_image: [H,W] the rendered dominant object id; object_features: id -> [D] feature of
    every object of the map (only visible ones are candidates of the paper's rule; the extension
    pass, on when ``extend_overlap`` > 0, sees every rendered object).
    """
    ids, _ = visible_objects(object_id_image, visible_pixels)
    ids = np.array([i for i in ids if int(i) in object_features], dtype=np.int64)
    d = det_features.shape[1] if det_features.ndim == 2 else 0
    feats = (
        np.stack([np.asarray(object_features[int(i)], dtype=np.float64) for i in ids])
        if len(ids)
        else np.zeros((0, d))
    )
    s_geo, s_sem, s = association_scores(masks, det_features, object_id_image, ids, feats, w_geo)
    out = Association(visible_ids=[int(i) for i in ids], scores=s, s_geo=s_geo, s_sem=s_sem)
    for i, j in greedy_assign(s, sim_threshold):
        out.matches[i] = int(ids[j])
    unmatched = [i for i in range(len(masks)) if i not in out.matches]
    if extend_overlap > 0 and unmatched:
        taken = set(out.matches.values())
        for i, oid in extension_matches(masks, det_features, object_id_image, object_features,
                                        unmatched, extend_overlap, extend_sim,
                                        taken).items():  # fmt: skip
            out.matches[i] = oid
            out.extended.append(i)
        out.extended.sort()
    out.new = [i for i in range(len(masks)) if i not in out.matches]
    return out


def extension_matches(
    masks: np.ndarray,
    det_features: np.ndarray,
    object_id_image: np.ndarray,
    object_features: dict[int, np.ndarray],
    rows: list[int],
    min_overlap: float,
    min_sim: float,
    taken: set[int] | frozenset[int] = frozenset(),
) -> dict[int, int]:
    """The extension pass (module docstring) for detections ``rows``: row -> object id, one-to-one,
    never an object of ``taken`` (those matched by the paper's pass in this frame)."""
    ids, counts = visible_objects(object_id_image, 0)  # every rendered object
    keep = [k for k, i in enumerate(ids) if int(i) in object_features and int(i) not in taken]
    ids, counts = ids[keep], counts[keep]
    if len(ids) == 0 or not rows:
        return {}
    feats = np.stack([np.asarray(object_features[int(i)], dtype=np.float64) for i in ids])
    if det_features.shape[1] != feats.shape[1]:
        return {}  # the paper's pass already raised for a real mismatch; nothing to extend
    sem = (_normalise(det_features[rows]) @ _normalise(feats).T) / 2 + 0.5
    candidates = []  # (overlap, row, object id)
    for r, i in enumerate(rows):
        hit, inter = np.unique(object_id_image[masks[i]], return_counts=True)
        area = int(masks[i].sum())
        for h, c in zip(hit, inter, strict=True):
            k = np.searchsorted(ids, h)
            if h <= 0 or k >= len(ids) or ids[k] != h or sem[r, k] < min_sim:
                continue
            ov = c / max(min(area, int(counts[k])), 1)
            if ov >= min_overlap:
                candidates.append((float(ov), i, int(h)))
    return dict(greedy_pairs(candidates, min_overlap))
