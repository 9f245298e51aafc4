"""Change detection and the local map/graph update.

Per frame, with the pose refined and the map rendered at it:

1. **Candidates** (:func:`frustum_fractions`): objects with more than ``frustum_fraction`` of their
   Gaussians inside the frustum.
2. **Per-object evidence** (:func:`object_verdict`, pure on images): the object is rendered alone
   (``subset=``); its mask is where its own silhouette exceeds ``object_silhouette`` (eroded by
   ``mask_erosion`` pixels so that a pose error of a pixel or two does not put background into it).
   Mask pixels where the full map renders something nearer than the object (another mapped object
   in front) are *occluded*; an object with less than ``visible_fraction`` of its mask unoccluded
   is no candidate this frame. On the remaining pixels with a valid observed depth:

   - depth: ``d = D_obs - D_obj``. More than ``front_fraction`` of pixels with ``d < -tol`` means
     something not in the map stands in front: no verdict (a person or a new object hides it; this
     is not evidence of absence). More than ``depth_fraction`` with ``d > tol`` means the sensor
     sees *through* where the object was (e.g. the table top or the wall behind it): **changed**.
     ``tol = depth_tolerance + depth_tolerance_rel * D_obj``.
   - appearance: SSIM (``gsg_core.metrics.ssim`` with the mask) between the object's own render,
     composited over the observation (``C_obj + (1 - S_obj) C_obs``, so that the SSIM window at the
     mask border sees the real surroundings instead of black), and the observation. SSIM below
     ``change_threshold`` (delta_change = 0.15): **changed** (replaced by something at a similar
     depth that looks different). Otherwise **present**.

   Depth decides first because it is what separates "background at another depth" from "the same
   object under other lighting"; SSIM decides where depth cannot (a replacement of similar shape).
3. **Evidence over frames** (:class:`EvidenceLog`): an object is deleted when ``evidence_frames``
   (default 2) frames voted *changed* since its last *present* vote. One bad frame (motion blur, a
   tracking glitch) therefore deletes nothing, and a single *present* vote resets the count.
4. **Local update** (:func:`delete_objects`): the object's Gaussians and its table entry go; the
   graph node goes (see :mod:`gsg_core.graph.scene_graph`); the mapping step that follows re-associates
   the detections against the remaining objects and starts new objects for the rest; views that
   show the old state go, so that they do not resurrect the deleted geometry (an update clears
   its keyframes; within one run, :func:`drop_stale_views`).
5. **Events** (:func:`finalize_events`): "disappeared" for deletions, "appeared" for objects created
   during the update, and a disappearance plus an appearance of the same label with feature cosine
   at least ``moved_feature_similarity`` become one "moved" event that keeps the old id
   (:func:`merge_moves`); a pair closer than the object's own size noise is no move and no
   event: the object is put back as it was (:func:`is_a_move`, :func:`restore_object`).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import networkx as nx
import numpy as np
import torch
import torch.nn.functional as F

from gsg_core.errors import ShapeError
from gsg_core.gaussians import (
    Gaussians,
    MapObject,
    ObjectTable,
    object_brightness,
    object_chroma_histogram,
    object_color,
    object_extents,
)
from gsg_core.graph import scene_graph as sg
from gsg_core.io.atomic import atomic_write_text
from gsg_core.mapping.keyframes import Keyframe
from gsg_core.mapping.mapper import MapState
from gsg_core.metrics import ssim
from gsg_core.rendering import Renderer
from gsg_core.types import Camera

log = logging.getLogger(__name__)

CHANGES_FILE = "changes.jsonl"
"""The events file inside a map folder."""


@dataclass
class UpdateConfig:
    """Change-detection parameters."""

    detect_changes: bool = False
    """In ``gsg run``: also detect changes within one long sequence (always on in ``gsg update``)."""
    change_threshold: float = 0.15
    """delta_change: SSIM below this between the rendered object and the observation = changed."""
    frustum_fraction: float = 0.5
    """An object is a candidate when more than this fraction of its Gaussians is in the frustum."""
    object_silhouette: float = 0.5
    """The object's rendered mask: pixels where its own silhouette (rendered alone) exceeds this."""
    mask_erosion: int = 1
    """Erode the object's mask by this many pixels before comparing (tolerates small pose errors)."""
    occlusion_tolerance: float = 0.05
    """A mask pixel is occluded by the map when the full render is nearer than the object by more
    than this (metres)."""
    visible_fraction: float = 0.35
    """An object is judged only when at least this fraction of its mask is not occluded by the map
    (0.5 left a removed cup behind a newly placed vase unjudged after one 'changed' vote: 43 % and
    36 % of its mask were visible in later frames; benchmark scene 6)."""
    min_pixels: int = 30
    """Fewer comparable pixels than this: no verdict for the object in this frame."""
    depth_tolerance: float = 0.05
    """Absolute part of the depth tolerance (metres) between observed and rendered object depth."""
    depth_tolerance_rel: float = 0.02
    """Relative part of the depth tolerance (fraction of the rendered depth; sensor noise grows)."""
    depth_fraction: float = 0.5
    """Changed when more than this fraction of pixels shows the background behind the object."""
    front_fraction: float = 0.5
    """No verdict when more than this fraction of pixels sees something in front of the object."""
    vacated_fraction: float = 0.2
    """Changed also when the pixels that see behind the object, eroded by ``vacated_erosion``,
    are more than this fraction of the compared pixels (gsg; 0 = off): an asset moved by part of
    its length still covers much of its old mask, but the part it left is one solid region, while
    a pose error leaves only slivers along the silhouette (see docs/dynamic.md)."""
    vacated_erosion: int = 2
    """Erosion (pixels) of the seen-behind region before ``vacated_fraction`` applies."""
    color_fraction: float = 0.4
    """Changed also when more than this fraction of the compared pixels differ in colour by more
    than ``color_tolerance`` (gsg; 0 = off): SSIM hardly sees a flat surface replaced by another
    flat surface of another colour. On the 10 scenes of ``gsg bench dynamic`` the unchanged objects'
    votes reached 0.33 (99th percentile 0.25), the changed objects' median was 0.80."""
    color_tolerance: float = 0.15
    """Mean absolute RGB difference (colour in [0, 1]) that counts a pixel as differing."""
    evidence_frames: int = 2
    """Delete an object after this many frames voted 'changed' since its last 'present' vote (2:
    small objects are judged in only 2-5 frames of a short visit; see docs/dynamic.md)."""
    min_judged_gaussians: int = 10
    """Objects with fewer Gaussians are not judged (specks; ``min_pixels`` comparable pixels is
    what makes a verdict reliable: at 160x120, 2 of the 8 changes of benchmark scene 4 were small
    objects of 18-19 Gaussians that a limit of 20 never judged)."""
    min_object_gaussians: int = 20
    """A new object needs at least this many Gaussians to be reported as appeared."""
    moved_feature_similarity: float = 0.9
    """Disappeared + appeared objects with the same label and feature cosine >= this = 'moved'."""
    moved_max_chroma: float = 0.08
    """Disappeared + appeared objects whose mean-colour chromaticities rgb/(r+g+b) differ by more
    than this (L2) are two objects, not one moved (gsg; 0 = off): with label-only features every
    object of one label looks the same, so a removed book and a newly placed one were merged."""
    moved_max_histogram: float = 0.5
    """... and their chromaticity histograms within this Hellinger distance (0 = not used; see
    docs/dynamic.md for how 0.5 was chosen and checked)."""
    moved_max_brightness_ratio: float = 0.0
    """... and their median brightnesses within this factor (0 = not used: 1.7 helped on the four
    benchmark scenes it was chosen on and cost one change on the six others)."""
    min_move_distance: float = 0.05
    """A disappearance + appearance pair (same object by label, feature and colour) whose centres
    lie closer than max(this (metres), ``min_move_fraction`` x the largest side of the object's
    box) is no move: the object did not change, its evidence and its new detection were noise. It
    keeps its id and the Gaussians it had, the new ones are dropped, and no event is written
    (:func:`is_a_move`)."""
    min_move_fraction: float = 0.1
    """... the part of the object's own size (largest side of its box where it was) that its
    centre may wander between two mappings of it (a box spans the 2nd..98th percentile of its
    Gaussians: its centre moves with what was seen of it)."""
    carried_distance: float = 0.3
    """An object that stood on an asset which moved is 'moved' with it when a new object of its
    label (and feature, colour) lies within this distance (metres) of its old centre shifted by
    the asset's displacement (:func:`merge_carried`)."""
    fragment_distance: float = 0.15
    """New objects (the born ones, gsg_core.dynamic.session) of one label closer than this (m) are
    merged into one before the events are made (a small object that never reaches delta_pix
    pixels restarts every frame)."""
    fragment_gap: float = 0.05
    """... and new objects of one label whose boxes are less than this apart (m; 0 = not used): a
    large object can be started twice, from two ends."""
    appeared_over_map: float = 0.5
    """gsg run with detect_changes: a new object counts as born (it may be reported as appeared)
    when the map already rendered a surface (silhouette >= 0.5) over at least this fraction of its
    first mask and an earlier view saw through its place (this fraction of the Gaussians that view
    sees lie in front of the surface it observed); see gsg_core.dynamic.session for the other
    ways. Otherwise it is only first seen."""
    min_appeared_observations: int = 2
    """A new object is reported as 'appeared' only when seen in at least this many frames."""
    judge_new_objects: bool = False
    """Also judge the born objects (gsg update: those it started; within one run: see
    gsg_core.dynamic.session). Default: only the others (an update: the loaded map's)."""
    keep_old_keyframes: bool = False
    """gsg update: start from the loaded map's keyframes (default: the new visit's only)."""
    depth_error_factor: float = 10.0
    """gsg update, and gsg run with detect_changes: the mapper's densification factor for new
    geometry in front (the paper's 50 suits a first visit; on a second visit the background behind
    a new object is already mapped, so 50 x the median depth error would leave most new objects
    without Gaussians)."""
    keep_new_geometry: bool = True
    """Deleting an object keeps the Gaussians it gained during its evidence (gsg update: those the
    update added to a loaded object; within one run: those added since its last 'present' vote,
    see ``ChangeDetector._reference``), at least ``min_object_gaussians``, as a new object of its
    label (gsg): they were seeded from detections associated with it, i.e. where it is seen now (a
    moved sofa is associated with its old self until the evidence deletes it), and deleting them
    leaves the last frames to map it again."""
    asset_children: Literal["reparent", "delete"] = "reparent"
    """Deleting an Asset: re-parent children still in the map by the support rule, or delete them."""

    def __post_init__(self) -> None:
        from gsg_core.errors import ConfigError

        for name in ("frustum_fraction", "object_silhouette", "visible_fraction", "depth_fraction",
                     "front_fraction", "vacated_fraction", "color_fraction", "color_tolerance",
                     "appeared_over_map", "moved_max_histogram"):  # fmt: skip
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"update.{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("change_threshold", "moved_feature_similarity"):
            if not -1.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"update.{name} must be in [-1, 1], got {getattr(self, name)}")
        for name in ("mask_erosion", "occlusion_tolerance", "min_pixels", "depth_tolerance",
                     "depth_tolerance_rel", "vacated_erosion", "min_judged_gaussians",
                     "min_object_gaussians", "moved_max_chroma", "carried_distance",
                     "fragment_distance", "fragment_gap", "min_appeared_observations",
                     "min_move_distance", "min_move_fraction"):  # fmt: skip
            if not getattr(self, name) >= 0 or not math.isfinite(getattr(self, name)):
                raise ConfigError(f"update.{name} must be >= 0, got {getattr(self, name)}")
        ratio = self.moved_max_brightness_ratio
        if not (ratio == 0 or 1.0 <= ratio < math.inf):
            raise ConfigError(
                f"update.moved_max_brightness_ratio must be 0 (not used) or >= 1, got {ratio}"
            )
        if self.evidence_frames < 1:
            raise ConfigError(f"update.evidence_frames must be >= 1, got {self.evidence_frames}")
        if not 0.0 < self.depth_error_factor < math.inf:
            raise ConfigError(
                f"update.depth_error_factor must be > 0, got {self.depth_error_factor}"
            )


Verdict = Literal["present", "changed", "occluded", "unknown"]


@dataclass
class ObjectEvidence:
    """What one frame says about one object."""

    object_id: int
    verdict: Verdict
    n_mask: int = 0
    """Pixels of the object's eroded rendered mask."""
    n_compared: int = 0
    """Unoccluded mask pixels with a valid observed depth."""
    behind_fraction: float = float("nan")
    """Fraction of compared pixels whose observed depth lies beyond the object."""
    front_fraction: float = float("nan")
    """Fraction of compared pixels whose observed depth lies in front of the object."""
    ssim: float = float("nan")
    """Masked SSIM between the object's render (composited) and the observation."""
    vacated_fraction: float = float("nan")
    """Seen-behind pixels left after eroding that region, as a fraction of the compared pixels."""
    color_fraction: float = float("nan")
    """Fraction of compared pixels whose colour differs by more than ``color_tolerance``."""
    reason: str = ""


def frustum_fractions(in_frustum: torch.Tensor, object_ids: torch.Tensor) -> dict[int, float]:
    """Fraction of each object's Gaussians inside the frustum ({id: fraction}, ids > 0 only).

    in_frustum: [N] bool from the full render; object_ids: [N] int.
    """
    if in_frustum.shape != object_ids.shape:
        raise ShapeError(f"frustum_fractions: {list(in_frustum.shape)} vs {list(object_ids.shape)}")
    ids = object_ids.long()
    pos = ids > 0
    if not bool(pos.any()):
        return {}
    n = int(ids.max()) + 1
    total = torch.bincount(ids[pos], minlength=n)
    inside = torch.bincount(ids[pos & in_frustum.bool()], minlength=n)
    nz = torch.nonzero(total).flatten().tolist()
    return {i: float(inside[i]) / float(total[i]) for i in nz}


def erode(mask: torch.Tensor, pixels: int) -> torch.Tensor:
    """Binary erosion of an [H,W] bool mask by a (2p+1) square. The image border does not erode
    (an object cut by the border continues beyond it)."""
    if pixels <= 0:
        return mask
    k = 2 * pixels + 1
    m = (~mask).float()[None, None]
    grown = F.max_pool2d(m, k, stride=1, padding=pixels)[0, 0] > 0
    return mask & ~grown


def object_verdict(
    object_id: int,
    obj_color: torch.Tensor,
    obj_depth: torch.Tensor,
    obj_sil: torch.Tensor,
    full_depth: torch.Tensor,
    full_sil: torch.Tensor,
    obs_rgb: torch.Tensor,
    obs_depth: torch.Tensor,
    cfg: UpdateConfig,
) -> ObjectEvidence:
    """The verdict of one frame on one object (rules in the module docstring).

    obj_*: the object rendered alone: colour [H,W,3], depth [H,W] (sum w z), silhouette [H,W].
    full_*: the whole map rendered at the same pose. obs_*: the observation (rgb in [0,1], depth in
    metres, 0 = invalid). All on one device; nothing here needs gradients.
    """
    with torch.no_grad():
        mask = erode(obj_sil > cfg.object_silhouette, cfg.mask_erosion)
        n_mask = int(mask.sum())
        if n_mask < cfg.min_pixels:
            return ObjectEvidence(object_id, "unknown", n_mask, reason="mask too small")
        z_obj = obj_depth / obj_sil.clamp_min(1e-6)
        z_full = torch.where(full_sil > 1e-6, full_depth / full_sil.clamp_min(1e-6), torch.inf)
        unocc = mask & (z_full > z_obj - cfg.occlusion_tolerance)
        if int(unocc.sum()) < cfg.visible_fraction * n_mask:
            return ObjectEvidence(
                object_id, "occluded", n_mask, int(unocc.sum()), reason="occluded by the map"
            )
        cmp = unocc & (obs_depth > 0)
        n = int(cmp.sum())
        if n < cfg.min_pixels:
            return ObjectEvidence(
                object_id, "unknown", n_mask, n, reason="too few pixels with depth"
            )
        d = (obs_depth - z_obj)[cmp]
        tol = cfg.depth_tolerance + cfg.depth_tolerance_rel * z_obj[cmp]
        seen_behind = d > tol
        behind = float(seen_behind.float().mean())
        front = float((d < -tol).float().mean())
        behind_img = torch.zeros_like(cmp)
        behind_img[cmp] = seen_behind
        vacated = float(erode(behind_img, cfg.vacated_erosion).sum()) / n
        comp = obj_color + (1.0 - obj_sil.clamp(0, 1))[..., None] * obs_rgb
        s = float(ssim(comp, obs_rgb, mask=cmp))
        diff = (comp - obs_rgb).abs().mean(-1)[cmp]
        colored = float((diff > cfg.color_tolerance).float().mean())
        ev = ObjectEvidence(object_id, "present", n_mask, n, behind, front, s, vacated, colored)
        if front > cfg.front_fraction:
            ev.verdict, ev.reason = "occluded", "something new in front"
        elif behind > cfg.depth_fraction:
            ev.verdict, ev.reason = "changed", "background seen behind"
        elif cfg.vacated_fraction > 0 and vacated > cfg.vacated_fraction:
            ev.verdict, ev.reason = "changed", "part of its place is empty"
        elif s < cfg.change_threshold:
            ev.verdict, ev.reason = "changed", "appearance differs (SSIM)"
        elif cfg.color_fraction > 0 and colored > cfg.color_fraction:
            ev.verdict, ev.reason = "changed", "colour differs"
        return ev


@dataclass
class EvidenceLog:
    """Votes per object across frames; an object is confirmed changed after ``evidence_frames``
    'changed' votes since its last 'present' vote ('occluded' / 'unknown' votes do not count)."""

    evidence_frames: int = 3
    streak: dict[int, int] = field(default_factory=dict)
    """Object id -> 'changed' votes since the last 'present' vote."""
    history: dict[int, list[tuple[int, str]]] = field(default_factory=dict)
    """Object id -> (frame, verdict) of every decisive vote, for diagnostics."""

    def add(self, frame: int, ev: ObjectEvidence) -> bool:
        """Record one verdict; True when the object is now confirmed changed."""
        if ev.verdict not in ("present", "changed"):
            return False
        self.history.setdefault(ev.object_id, []).append((frame, ev.verdict))
        if ev.verdict == "present":
            self.streak[ev.object_id] = 0
            return False
        self.streak[ev.object_id] = self.streak.get(ev.object_id, 0) + 1
        return self.streak[ev.object_id] >= max(self.evidence_frames, 1)

    def forget(self, obj_id: int) -> None:
        self.streak.pop(obj_id, None)


# ---------------------------------------------------------------------------------------------
# the local map update


def delete_objects(gaussians: Gaussians, objects: ObjectTable, ids: Iterable[int]) -> Gaussians:
    """Remove the Gaussians and table entries of ``ids``; returns the remaining Gaussians.

    Gaussians of every other object are kept unchanged, row for row, in their order.
    """
    ids = sorted(set(int(i) for i in ids))
    if not ids:
        return gaussians
    drop = torch.isin(
        gaussians.object_ids,
        torch.tensor(ids, dtype=gaussians.object_ids.dtype, device=gaussians.object_ids.device),
    )
    for i in ids:
        if i in objects:
            objects.remove(i)
    return gaussians.select(~drop)


def frozen_rows_of(gaussians: Gaussians, ids: list[int], frozen_rows: int) -> torch.Tensor:
    """[min(frozen_rows, N)] bool: which of the first ``frozen_rows`` Gaussians (the loaded map's)
    belong to the objects ``ids``."""
    loaded = gaussians.object_ids[:frozen_rows]
    return torch.isin(loaded, torch.tensor(ids, dtype=loaded.dtype))


def delete_from_state(state: MapState, ids: list[int]) -> int:
    """:func:`delete_objects` on ``state.gaussians`` / ``state.objects``; ``state.frozen_rows``
    loses the deleted Gaussians that lay in the frozen rows. Returns how many those were."""
    before = int(frozen_rows_of(state.gaussians, ids, state.frozen_rows).sum())
    state.gaussians = delete_objects(state.gaussians, state.objects, ids)
    state.frozen_rows -= before
    return before


def relabel_object(gaussians: Gaussians, objects: ObjectTable, new_id: int, old_id: int) -> None:
    """Give object ``new_id`` the id ``old_id`` (a 'moved' merge): its Gaussians and its table entry.

    ``old_id`` must no longer be in the table (it was deleted when it disappeared). Works in place.
    """
    if old_id in objects:
        raise ShapeError(f"relabel_object: id {old_id} is still in the map")
    gaussians.object_ids[gaussians.object_ids == new_id] = old_id
    obj = objects.remove(new_id)
    obj.id = old_id
    objects.objects[old_id] = obj


def sees_points(pose: np.ndarray, camera: Camera, points: np.ndarray) -> bool:
    """Whether any of ``points`` [M,3] (world, metres) lies in front of a camera at ``pose``
    ([4,4] camera-to-world) and projects into its image (occlusion not considered)."""
    pose = np.asarray(pose, dtype=np.float64)
    pc = (np.asarray(points, dtype=np.float64) - pose[:3, 3]) @ pose[:3, :3]
    pc = pc[pc[:, 2] > 1e-3]
    u = camera.fx * pc[:, 0] / pc[:, 2] + camera.cx
    v = camera.fy * pc[:, 1] / pc[:, 2] + camera.cy
    return bool(np.any((u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)))


def depths_seen(view: Keyframe, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth of each point, depth the view observed at its pixel), [K] each, for the ``points``
    [M,3] (world) that project into ``view``'s image in front of it, where it observed a depth."""
    pose = np.asarray(view.pose, dtype=np.float64)
    pc = (np.asarray(points, dtype=np.float64) - pose[:3, 3]) @ pose[:3, :3]
    pc = pc[pc[:, 2] > 1e-3]
    c = view.camera
    u = np.floor(c.fx * pc[:, 0] / pc[:, 2] + c.cx).astype(np.int64)
    v = np.floor(c.fy * pc[:, 1] / pc[:, 2] + c.cy).astype(np.int64)
    inside = (u >= 0) & (u < c.width) & (v >= 0) & (v < c.height)
    z_obs = np.asarray(view.depth, dtype=np.float64)[v[inside], u[inside]]
    valid = z_obs > 0
    return pc[inside, 2][valid], z_obs[valid]


def drop_views_before(state: MapState, points: np.ndarray | None, before: int) -> None:
    """Within one run: drop the keyframes and final-pass views taken before frame ``before``
    that see any of ``points`` [M,3] (None: every view before it). A view from before a change
    that sees the changed place shows the room as it was there: kept, it would make the
    optimiser rebuild what went or erase what came."""

    def stale(v: object) -> bool:
        if not isinstance(v, Keyframe):
            return True
        return v.index < before and (points is None or sees_points(v.pose, v.camera, points))

    state.keyframes = [v for v in state.keyframes if not stale(v)]
    state.final_views = [v for v in state.final_views if not stale(v)]


def drop_stale_views(state: MapState, gone: list[Disappearance], starts: dict[int, int]) -> None:
    """Within one run, after deleting the objects ``gone``: :func:`drop_views_before` the frame
    where each one's evidence began (``starts``) for where it was (``Disappearance.rows``); in
    the views that stay, the target instance image gets the id its kept geometry got
    (``kept_as``; else background) instead of the deleted id."""
    for d in gone:
        pts = d.rows.means.detach().cpu().numpy() if d.rows is not None else None
        drop_views_before(state, pts, starts.get(d.object_id, 0))
    for v in {id(v): v for v in state.keyframes + state.final_views}.values():
        for d in gone:
            hit = v.object_ids == d.object_id
            if hit.any():
                v.object_ids = np.where(hit, d.kept_as or 0, v.object_ids).astype(v.object_ids.dtype)


# ---------------------------------------------------------------------------------------------
# events


@dataclass
class ChangeEvent:
    """One line of ``changes.jsonl``."""

    type: Literal["disappeared", "appeared", "moved"]
    object_id: int
    label: str
    center: list[float]
    frame: int
    timestamp: float
    previous_center: list[float] | None = None
    """Only for 'moved': where the object was."""

    def to_json(self) -> dict:
        d = asdict(self)
        if self.type != "moved":
            d.pop("previous_center")
        keys = ("type", "object_id", "label", "center", "previous_center", "frame", "timestamp")
        return {k: d[k] for k in keys if k in d}


@dataclass
class ObjectChange:
    """An object at the moment it changed: its last state (deleted) or its new one (started)."""

    object_id: int
    label: str
    center: np.ndarray
    feature: np.ndarray
    frame: int
    timestamp: float
    size: np.ndarray | None = None
    """Extent [3] of the object's box (bbox_max - bbox_min), for telling same-looking objects apart."""
    color: np.ndarray | None = None
    """Opacity-weighted mean colour [3] of its Gaussians (gsg_core.gaussians.object_color)."""
    chroma_hist: np.ndarray | None = None
    """Histogram of its Gaussians' chromaticities (gsg_core.gaussians.object_chroma_histogram)."""
    brightness: float | None = None
    """Median brightness of its Gaussians (gsg_core.gaussians.object_brightness)."""


def colour_fields(gaussians: Gaussians, obj_id: int) -> dict:
    """The colour fields of an ObjectChange for one object: color, chroma_hist, brightness."""
    return {
        "color": object_color(gaussians, obj_id),
        "chroma_hist": object_chroma_histogram(gaussians, obj_id),
        "brightness": object_brightness(gaussians, obj_id),
    }


@dataclass
class Disappearance(ObjectChange):
    """An object deleted during the update (kept until the end to merge with an appearance)."""

    children: tuple[int, ...] = ()
    """Ids of the objects that stood on it in the scene graph when it was deleted."""
    rows: Gaussians | None = None
    """Its Gaussians where it was (those its centre is measured on), kept to put it back when its
    move turns out to be none (:func:`is_a_move`)."""
    rows_frozen: bool = False
    """``rows`` lay in the state's frozen rows (the loaded map of an update)."""
    entry: MapObject | None = None
    """Its table entry when it was deleted."""
    kept_as: int | None = None
    """Id of the new object made from the Gaussians it gained during the evidence
    (``keep_new_geometry``), if any."""


@dataclass
class Appearance(ObjectChange):
    """An object started during the update and still in the map at the end."""


def collect_appearances(
    gaussians: Gaussians,
    objects: ObjectTable,
    born: dict[int, tuple[int, float]],
    cfg: UpdateConfig,
    colours: dict[int, dict] | None = None,
) -> list[Appearance]:
    """Appearances of the objects in ``born`` (id -> (frame, timestamp) of their first frame) that
    are still in the map, seen in at least ``min_appeared_observations`` frames and holding at
    least ``min_object_gaussians`` Gaussians (smaller ones are fragments or noise). ``colours``:
    id -> :func:`colour_fields` measured earlier, used instead of the map's where given."""
    out = []
    for oid, (fi, ts) in sorted(born.items()):
        if oid not in objects:
            continue
        o = objects[oid]
        center, lo, hi, cnt = object_extents(gaussians, oid)
        if o.n_obs >= cfg.min_appeared_observations and cnt >= cfg.min_object_gaussians:
            col = (colours or {}).get(oid) or colour_fields(gaussians, oid)
            out.append(Appearance(oid, o.label, center, o.feature.copy(), fi, ts, hi - lo,
                                  **col))  # fmt: skip
    return out


SIZE_CLEARLY_DIFFERENT = float(np.log(2.0))
"""size_difference above which two boxes are taken to be different objects (2x in each extent)."""


def size_difference(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Mean |log ratio| of two box extents [3], each sorted (orientation-free); 0 when either is
    unknown. 0 = same size, log(2) = twice as large in every dimension."""
    if a is None or b is None:
        return 0.0
    sa = np.sort(np.maximum(np.asarray(a, dtype=np.float64).reshape(3), 1e-3))
    sb = np.sort(np.maximum(np.asarray(b, dtype=np.float64).reshape(3), 1e-3))
    return float(np.mean(np.abs(np.log(sa / sb))))


def chroma_distance(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """L2 distance of the chromaticities rgb / (r + g + b) of two mean colours [3]; 0 when
    either is unknown or black. Brightness changes with the lighting of a new place; the
    chromaticity of an object's colour stays."""
    if a is None or b is None:
        return 0.0
    sa, sb = float(np.sum(a)), float(np.sum(b))
    if sa <= 1e-6 or sb <= 1e-6:
        return 0.0
    return float(np.linalg.norm(np.asarray(a) / sa - np.asarray(b) / sb))


def histogram_distance(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Hellinger distance sqrt(1 - sum sqrt(a b)) of two normalised histograms, in [0, 1]; 0 when
    either is unknown."""
    if a is None or b is None:
        return 0.0
    return float(np.sqrt(max(0.0, 1.0 - float(np.sum(np.sqrt(np.asarray(a) * np.asarray(b)))))))


def brightness_ratio(a: float | None, b: float | None) -> float:
    """max/min of two brightnesses (>= 1); 1 when either is unknown or black."""
    if a is None or b is None or min(a, b) <= 1e-6:
        return 1.0
    return max(a, b) / min(a, b)


def looks_alike(g: ObjectChange, a: ObjectChange, max_chroma: float = 0.0,
                max_histogram: float = 0.0, max_brightness_ratio: float = 0.0) -> bool:  # fmt: skip
    """The colour tests of a move (each off at 0): mean chromaticities within ``max_chroma``,
    chromaticity histograms within ``max_histogram`` (:func:`histogram_distance`), median
    brightnesses within a factor ``max_brightness_ratio``."""
    return (
        (max_chroma <= 0 or chroma_distance(g.color, a.color) <= max_chroma)
        and (max_histogram <= 0 or histogram_distance(g.chroma_hist, a.chroma_hist) <= max_histogram)
        and (max_brightness_ratio <= 0
             or brightness_ratio(g.brightness, a.brightness) <= max_brightness_ratio)
    )  # fmt: skip


def _cos(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0 or nb == 0:
        return 0.0
    return float(np.dot(a, b) / (na * nb))


def merge_moves(
    gone: list[Disappearance],
    new: list[Appearance],
    min_similarity: float,
    max_chroma: float = 0.0,
    max_histogram: float = 0.0,
    max_brightness_ratio: float = 0.0,
) -> tuple[list[tuple[Disappearance, Appearance]], list[Disappearance], list[Appearance]]:
    """Pair disappearances with appearances of the same label and feature cosine >= threshold
    that pass the colour tests of :func:`looks_alike` (a moved object keeps its colours).

    Greedy by highest cosine (to 3 decimals); among equals a pair whose box sizes clearly differ
    (:func:`size_difference` above ``SIZE_CLEARLY_DIFFERENT``: a moved object keeps its size, while
    label-only features make all objects of one label identical) ranks after those of similar
    size, then the closer chromaticity (to 0.01), then the shorter distance between the centres.
    Only a clear size difference counts: boxes of partly seen objects are noisy, and ranking by the
    raw size difference cross-paired two same-size laptops on benchmark scene 0. Each side is used
    once. Returns (pairs, unpaired
    disappearances, unpaired appearances).
    """
    cands = []
    for i, g in enumerate(gone):
        for j, a in enumerate(new):
            if g.label != a.label:
                continue
            s = _cos(g.feature, a.feature)
            chroma = chroma_distance(g.color, a.color)
            if s >= min_similarity and looks_alike(g, a, max_chroma, max_histogram,
                                                   max_brightness_ratio):  # fmt: skip
                dist = float(np.linalg.norm(np.asarray(g.center) - np.asarray(a.center)))
                clearly_other = size_difference(g.size, a.size) > SIZE_CLEARLY_DIFFERENT
                cands.append((-round(s, 3), clearly_other, round(chroma, 2), dist, i, j))
    cands.sort()
    used_g, used_a, pairs = set(), set(), []
    for *_, i, j in cands:
        if i in used_g or j in used_a:
            continue
        used_g.add(i)
        used_a.add(j)
        pairs.append((gone[i], new[j]))
    return (
        pairs,
        [g for i, g in enumerate(gone) if i not in used_g],
        [a for j, a in enumerate(new) if j not in used_a],
    )


def _center_list(c: np.ndarray) -> list[float]:
    return [float(x) if math.isfinite(float(x)) else 0.0 for x in np.asarray(c).reshape(3)]


def _pair_ok(g: ObjectChange, a: ObjectChange, cfg: UpdateConfig) -> bool:
    return (
        g.label == a.label
        and _cos(g.feature, a.feature) >= cfg.moved_feature_similarity
        and looks_alike(g, a, *_colour_limits(cfg))
    )


def _colour_limits(cfg: UpdateConfig) -> tuple[float, float, float]:
    return cfg.moved_max_chroma, cfg.moved_max_histogram, cfg.moved_max_brightness_ratio


def move_threshold(size: np.ndarray | None, cfg: UpdateConfig) -> float:
    """The shortest move (metres) of an object whose box has extent ``size`` [3]:
    max(``min_move_distance``, ``min_move_fraction`` x its largest side)."""
    side = float(np.max(size)) if size is not None and np.all(np.isfinite(size)) else 0.0
    return max(cfg.min_move_distance, cfg.min_move_fraction * side)


def is_a_move(g: ObjectChange, a: ObjectChange, cfg: UpdateConfig) -> bool:
    """Whether a paired disappearance ``g`` and appearance ``a`` moved: their centres lie at least
    :func:`move_threshold` of ``g``'s box apart."""
    dist = float(np.linalg.norm(np.asarray(a.center) - np.asarray(g.center)))
    return dist >= move_threshold(g.size, cfg)


def restore_object(state: MapState, g: Disappearance, new_id: int) -> None:
    """Undo a deletion that was no change: object ``g.object_id`` gets back its table entry and the
    Gaussians it had (``g.rows``; into the frozen rows when they came from there), and the new
    object ``new_id`` that took its place is dropped. Without kept rows, the new object takes the
    old id (:func:`relabel_object`)."""
    if g.rows is None or len(g.rows) == 0 or g.entry is None:
        relabel_object(state.gaussians, state.objects, new_id, g.object_id)
        return
    if g.object_id in state.objects:
        raise ShapeError(f"restore_object: id {g.object_id} is still in the map")
    delete_from_state(state, [new_id])
    rows = g.rows
    if g.rows_frozen:
        k = state.frozen_rows
        head = state.gaussians.select(torch.arange(k))
        tail = state.gaussians.select(torch.arange(k, len(state.gaussians)))
        state.gaussians = head.cat(rows).cat(tail)
        state.frozen_rows += len(rows)
    else:
        state.gaussians = state.gaussians.cat(rows)
    g.entry.id = g.object_id
    state.objects.objects[g.object_id] = g.entry


def merge_carried(
    gone: list[Disappearance],
    new: list[Appearance],
    state,
    cfg: UpdateConfig,
) -> tuple[
    list[tuple[Disappearance, Appearance]], list[Disappearance], list[Appearance], list[int]
]:
    """Moves of assets and of the objects they carried, paired before the other moves.

    An asset that disappeared with objects on it (``Disappearance.children``) and reappeared
    elsewhere (paired as in :func:`merge_moves`) moved by ``shift`` = new centre - old centre. Each
    of its children then moved with it when an unpaired new object passing :func:`merge_moves`'
    tests (label, feature, colour) lies within ``carried_distance`` of the child's old centre +
    ``shift`` (the nearest one). The child is paired with it whether its own evidence already
    deleted it or not: what stands on a sofa is often flat, looks like the seat it left, and is
    never judged changed, and the other objects of its label must not claim its new place.
    A child still in the map is recorded as a Disappearance now (its old Gaussians are stale).

    ``state`` has ``gaussians`` and ``objects``. Returns (pairs, remaining disappearances,
    remaining appearances, ids of children still in the map that must be deleted).
    """
    asset_pairs, _, _ = merge_moves([g for g in gone if g.children], new,
                                    cfg.moved_feature_similarity, *_colour_limits(cfg))  # fmt: skip
    asset_pairs = [(g, a) for g, a in asset_pairs if is_a_move(g, a, cfg)]
    pairs = list(asset_pairs)
    used = {id(x) for p in asset_pairs for x in p}
    gone_by_id = {g.object_id: g for g in gone}
    delete: list[int] = []
    for g, a in asset_pairs:
        shift = np.asarray(a.center) - np.asarray(g.center)
        for cid in g.children:
            d = gone_by_id.get(cid)
            if d is not None and id(d) in used:
                continue
            if d is None:
                if cid not in state.objects:
                    continue
                o = state.objects[cid]
                center, lo, hi, cnt = object_extents(state.gaussians, cid)
                if cnt == 0:
                    continue
                d = Disappearance(cid, o.label, center, o.feature.copy(), a.frame, a.timestamp,
                                  hi - lo, **colour_fields(state.gaussians, cid))  # fmt: skip
            target = np.asarray(d.center) + shift
            near = [
                (float(np.linalg.norm(np.asarray(c.center) - target)), j)
                for j, c in enumerate(new)
                if id(c) not in used and _pair_ok(d, c, cfg)
            ]
            near = [x for x in near if x[0] <= cfg.carried_distance]
            if not near:
                continue
            c = new[min(near)[1]]
            pairs.append((d, c))
            used.update((id(d), id(c)))
            if cid not in gone_by_id:
                delete.append(cid)
    return (
        pairs,
        [g for g in gone if id(g) not in used],
        [a for a in new if id(a) not in used],
        delete,
    )


def finalize_events(
    gone: list[Disappearance],
    new: list[Appearance],
    state: MapState,
    cfg: UpdateConfig,
) -> list[ChangeEvent]:
    """Turn a run's deletions and new objects into events, merging moves.

    Moves of assets and what they carried are paired first (:func:`merge_carried`; carried
    objects still in the map lose their old Gaussians, and ``state.frozen_rows`` those of them it
    counted), then the rest (:func:`merge_moves`). A merged move relabels the new object's
    Gaussians and table entry with the old id, in place. The 'moved' event carries the
    frame/timestamp of whichever of the two happened later. Events are sorted by frame, then type,
    then id.
    """
    carried, gone, new, stale = merge_carried(gone, new, state, cfg)
    if stale:
        delete_from_state(state, stale)
    pairs, lone_gone, lone_new = merge_moves(gone, new, cfg.moved_feature_similarity,
                                             *_colour_limits(cfg))  # fmt: skip
    events: list[ChangeEvent] = []
    for g, a in carried + pairs:
        if not is_a_move(g, a, cfg):
            restore_object(state, g, a.object_id)
            log.info("object %d (%s): came back %.3f m from where it was: no change",
                     g.object_id, g.label,
                     float(np.linalg.norm(np.asarray(a.center) - np.asarray(g.center))))  # fmt: skip
            continue
        relabel_object(state.gaussians, state.objects, a.object_id, g.object_id)
        center, _, _, _ = object_extents(state.gaussians, g.object_id)
        later = g if g.frame >= a.frame else a
        events.append(
            ChangeEvent(
                "moved",
                g.object_id,
                g.label,
                _center_list(center),
                later.frame,
                later.timestamp,
                previous_center=_center_list(g.center),
            )
        )
    for g in lone_gone:
        events.append(
            ChangeEvent(
                "disappeared", g.object_id, g.label, _center_list(g.center), g.frame, g.timestamp
            )
        )
    for a in lone_new:
        events.append(
            ChangeEvent(
                "appeared", a.object_id, a.label, _center_list(a.center), a.frame, a.timestamp
            )
        )
    order = {"disappeared": 0, "moved": 1, "appeared": 2}
    events.sort(key=lambda e: (e.frame, order[e.type], e.object_id))
    return events


def events_jsonl(events: Iterable[ChangeEvent]) -> str:
    """The text of ``changes.jsonl``: one JSON object per line."""
    return "".join(json.dumps(e.to_json()) + "\n" for e in events)


def changes_files(events: Iterable[ChangeEvent]) -> dict[str, str]:
    """``{CHANGES_FILE: text}`` for ``gsg_core.io.store.save_map(extra_files=...)``, so the events
    are saved inside the map's atomic swap."""
    return {CHANGES_FILE: events_jsonl(events)}


def announce_events(events: Iterable[ChangeEvent]) -> None:
    """Call the ``gsg_change_event`` hook once per event (after the map is saved)."""
    from gsg_core.registry import default_registry

    hook = default_registry().hook()
    for e in events:
        hook.gsg_change_event(event=e.to_json())


def write_events(path: str | Path, events: Iterable[ChangeEvent]) -> Path:
    """Write ``changes.jsonl`` atomically on its own (a map save passes it to
    ``gsg_core.io.store.save_map(extra_files=...)`` instead, inside the map's swap)."""
    return atomic_write_text(path, events_jsonl(events))


def read_events(path: str | Path) -> list[dict]:
    """Read a ``changes.jsonl`` back as a list of dicts (blank lines skipped)."""
    from gsg_core.errors import MapFormatError

    out = []
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise MapFormatError(f"{path}:{n}: not a JSON line: {exc}") from None
    return out


# ---------------------------------------------------------------------------------------------
# the per-frame step (called by the run loop, gsg_core.run: in ``gsg update``, and in ``gsg run``
# when ``update.detect_changes`` is on)


@dataclass
class FrameChanges:
    """What change detection did in one frame."""

    evidence: list[ObjectEvidence] = field(default_factory=list)
    """The verdict on every candidate object."""
    deleted: list[Disappearance] = field(default_factory=list)
    """Objects confirmed changed and deleted in this frame (asset children included)."""
    rows_deleted_before: int = 0
    """How many deleted Gaussians lay in the state's frozen rows."""


class ChangeDetector:
    """Change detection on a map state (gsg_core.mapping.mapper.MapState) frame by frame.

    ``graph`` (a scene-graph DiGraph, optional) is kept in step with deletions through
    :func:`gsg_core.graph.scene_graph.remove_object`. Deleting an Asset removes it; its children that
    are not themselves confirmed changed are re-parented by the support rule (``asset_children:
    reparent``, the default), because an asset's absence says nothing about the objects that stood
    on it: each object's own evidence decides. If they went with the asset they collect their own
    evidence within a few frames (and reappear, merged as 'moved', where they now are); deleting
    them with the asset would report objects as gone that the camera still sees.
    """

    def __init__(self, cfg: UpdateConfig, renderer: Renderer, graph_cfg: sg.GraphConfig | None = None,
                 judge_ids: Callable[[int], bool] | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        self.renderer = renderer
        self.graph_cfg = graph_cfg
        self.judge_ids = judge_ids
        """Callable id -> bool: which objects are judged (default: all)."""
        self.log = EvidenceLog(cfg.evidence_frames)
        self._first_obs: dict[int, int] | None = None
        """n_obs of each object when this detector first saw the state (the loaded map's)."""
        self._reference: dict[int, tuple[int, int]] = {}
        """Object id -> (its Gaussians, its n_obs) once the frame of its last 'present' vote was
        mapped, or at its first 'changed' vote when it never had one: within one run (no frozen
        rows) its Gaussians up to then are where it was, those added since are where it is seen
        now (its detections are still associated with it until the evidence deletes it)."""
        self._present: list[int] = []
        """Objects that voted 'present' in the last step (their reference is taken at the next)."""
        self._streak_start: dict[int, int] = {}
        """Object id -> frame of the first 'changed' vote since its last 'present' one."""

    def step(
        self,
        frame_index: int,
        timestamp: float,
        camera: Camera,
        pose: np.ndarray,
        rgb: torch.Tensor,
        depth: torch.Tensor,
        state: MapState,
        graph: nx.DiGraph | None = None,
    ) -> FrameChanges:
        """Judge the candidate objects in this view and delete those confirmed changed.

        rgb [H,W,3] in [0,1], depth [H,W] metres. Deletes from ``state`` (its Gaussians, objects
        and frozen rows; its keyframes and final-pass views are cleared when anything was
        deleted, so that old views do not resurrect it) and from ``graph``. Logs each deletion.
        """
        cfg = self.cfg
        out = FrameChanges()
        g = state.gaussians
        if self._first_obs is None:
            self._first_obs = {o.id: o.n_obs for o in state.objects}
        if len(g) == 0 or len(state.objects) == 0:
            return out
        P = torch.as_tensor(pose, dtype=torch.float32, device=g.means.device)
        with torch.no_grad():
            full = self.renderer.render(g, camera, P, outputs=frozenset({"depth", "silhouette"}))
            fracs = frustum_fractions(full.in_frustum, g.object_ids)
            counts = torch.bincount(g.object_ids.clamp_min(0), minlength=1)
            for oid in self._present:  # mapped since their 'present' vote
                if oid in state.objects and oid < len(counts):
                    self._reference[oid] = (int(counts[oid]), state.objects[oid].n_obs)
            self._present = []
            confirmed: list[int] = []
            for oid, frac in sorted(fracs.items()):
                if oid not in state.objects or frac <= cfg.frustum_fraction:
                    continue
                if self.judge_ids is not None and not self.judge_ids(oid):
                    continue
                if int(counts[oid]) < cfg.min_judged_gaussians:
                    continue
                alone = self.renderer.render(
                    g,
                    camera,
                    P,
                    subset=g.object_ids == oid,
                    outputs=frozenset({"color", "depth", "silhouette"}),
                )
                ev = object_verdict(
                    oid,
                    alone.color,
                    alone.depth,
                    alone.silhouette,
                    full.depth,
                    full.silhouette,
                    rgb,
                    depth,
                    cfg,
                )
                out.evidence.append(ev)
                self._note_reference(ev, int(counts[oid]), state.objects[oid].n_obs, frame_index)
                if self.log.add(frame_index, ev):
                    confirmed.append(oid)
        if state.frozen_rows == 0:
            confirmed = [oid for oid in confirmed
                         if not self._mapped_where_it_was(oid, state, frame_index)]  # fmt: skip
        if confirmed:
            before = state.frozen_rows
            out.deleted = self._delete(confirmed, frame_index, timestamp, state, graph)
            out.rows_deleted_before = before - state.frozen_rows
        for d in out.deleted:
            log.info("frame %d: object %d (%s) gone", frame_index, d.object_id, d.label)
        return out

    def _delete(self, ids: list[int], frame_index: int, timestamp: float, state: MapState,
                graph: nx.DiGraph | None) -> list[Disappearance]:  # fmt: skip
        frozen_rows = state.frozen_rows
        ids = list(ids)
        kids_of: dict[int, tuple[int, ...]] = {}
        if graph is not None and self.graph_cfg is not None:
            extra: list[int] = []
            for oid in ids:
                if oid not in graph:
                    continue
                kids = sg.children(graph, oid)
                kids_of[oid] = tuple(kids)
                keep = kids if self.cfg.asset_children == "reparent" else []
                keep = [k for k in keep if k not in ids]
                removed = sg.remove_object(graph, oid, self.graph_cfg, keep_children=keep)
                extra += [r for r in removed if r != oid and r not in ids]
            ids += extra
        # where an object was is where the loaded map had it (within one run: its Gaussians up to
        # its reference, ``_reference``): Gaussians this run added to it may already lie at its new place (a
        # sofa moved half its length along the wall is still associated with its old self until
        # the evidence deletes it)
        in_loaded = frozen_rows_of(state.gaussians, ids, frozen_rows)
        added = {oid: self._added_rows(oid, state, frozen_rows) for oid in ids
                 if oid in state.objects}  # fmt: skip
        gone = []
        for oid in ids:
            if oid not in state.objects:
                continue
            o = state.objects[oid]
            own = state.gaussians.object_ids == oid
            old = own & ~added[oid][0] if added[oid] is not None else own
            g_old = state.gaussians
            if int(old.sum()) >= self.cfg.min_judged_gaussians:
                g_old = state.gaussians.select(old)
            center, lo, hi, _ = object_extents(g_old, oid)
            rows = g_old.select(g_old.object_ids == oid)
            gone.append(
                Disappearance(
                    oid,
                    o.label,
                    center,
                    o.feature.copy(),
                    frame_index,
                    timestamp,
                    hi - lo,
                    children=kids_of.get(oid, ()),
                    **colour_fields(g_old, oid),
                    rows=rows,
                    rows_frozen=g_old is not state.gaussians and frozen_rows > 0,
                    entry=o,
                )  # fmt: skip
            )
            self.log.forget(oid)
            self._reference.pop(oid, None)
        if self.cfg.keep_new_geometry:
            for d in gone:
                if added.get(d.object_id) is not None:
                    d.kept_as = self._split_added(d.object_id, state, *added[d.object_id])
        state.gaussians = delete_objects(state.gaussians, state.objects, ids)
        state.frozen_rows -= int(in_loaded.sum())
        # old views must not resurrect the deleted geometry
        if frozen_rows > 0:  # an update: its views since the load
            state.keyframes.clear()
            state.final_views.clear()
        else:
            starts = {d.object_id: self._streak_start.pop(d.object_id, frame_index) for d in gone}
            drop_stale_views(state, gone, starts)
        return gone

    def _note_reference(self, ev: ObjectEvidence, n_gaussians: int, n_obs: int,
                        frame_index: int) -> None:  # fmt: skip
        """Record the object's size for ``_reference`` (after a 'present' vote at the next step,
        once the frame was mapped; at a 'changed' vote when none is recorded) and the start of
        its 'changed' streak."""
        if ev.verdict == "present":
            self._present.append(ev.object_id)
            self._streak_start.pop(ev.object_id, None)
        elif ev.verdict == "changed":
            self._reference.setdefault(ev.object_id, (n_gaussians, n_obs))
            self._streak_start.setdefault(ev.object_id, frame_index)

    def _mapped_where_it_was(self, oid: int, state: MapState, frame_index: int) -> bool:
        """Within one run: whether object ``oid``, confirmed changed, went on being mapped where
        it stood while its evidence grew: at least ``min_object_gaussians`` Gaussians were added
        to it, and its box with them is centred less than :func:`move_threshold` from where its
        box was before them. Its own detections contradict the earlier votes (an object still
        being built, judged from a side the map had not seen yet): it is kept, and its evidence
        starts again from this frame's vote, cast on its whole geometry."""
        added = self._added_rows(oid, state, 0)
        if added is None or int(added[0].sum()) < max(self.cfg.min_object_gaussians, 1):
            return False
        g = state.gaussians
        old = (g.object_ids == oid) & ~added[0]
        if int(old.sum()) < self.cfg.min_judged_gaussians:
            return False
        c_old, lo, hi, _ = object_extents(g.select(old), oid)
        c_new = object_extents(g, oid)[0]
        if float(np.linalg.norm(c_new - c_old)) >= move_threshold(hi - lo, self.cfg):
            return False
        log.debug("object %d: confirmed changed, but mapped where it stood since: kept", oid)
        self.log.streak[oid] = 1
        self._reference[oid] = (int((g.object_ids == oid).sum()), state.objects[oid].n_obs)
        self._streak_start[oid] = frame_index
        return True

    def _added_rows(self, oid: int, state: MapState,
                    frozen_rows: int) -> tuple[torch.Tensor, int] | None:  # fmt: skip
        """([N] bool rows, n_obs before them) of the Gaussians object ``oid`` gained during the
        evidence: in an update, its rows after ``frozen_rows`` (the loaded map's) and the
        observations since this detector started; within one run, its rows beyond the first
        ones it had at its reference (``_reference``; rows keep their order: deletions and
        pruning keep it, new Gaussians are appended) and the observations since. None within one
        run for an object with no reference (an asset's child deleted with it)."""
        rows = state.gaussians.object_ids == oid
        o = state.objects[oid]
        if frozen_rows > 0:
            rows[:frozen_rows] = False
            return rows, (self._first_obs or {}).get(oid, o.n_obs)
        ref = self._reference.get(oid)
        if ref is None:
            return None
        rows[rows.nonzero()[: ref[0], 0]] = False
        return rows, ref[1]

    def _split_added(self, oid: int, state: MapState, rows: torch.Tensor,
                     first_obs: int) -> int | None:  # fmt: skip
        """``keep_new_geometry``: the Gaussians ``rows`` that object ``oid`` gained during the
        evidence become a new object (same label and feature; the observations it gained since
        ``first_obs``), unless there are fewer than ``min_object_gaussians`` of them. Returns the
        new object's id."""
        if int(rows.sum()) < max(self.cfg.min_object_gaussians, 1):
            return None
        o = state.objects[oid]
        new = state.objects.new_object(o.feature.copy(), o.label)
        new.n_obs = max(1, o.n_obs - first_obs)
        state.gaussians.object_ids[rows] = new.id
        log.debug("object %d: %d Gaussians added during the evidence kept as object %d", oid,
                  int(rows.sum()), new.id)  # fmt: skip
        return new.id
