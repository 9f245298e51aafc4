"""New objects of one run that are pieces of one thing: merged before appearances are counted."""

from __future__ import annotations

import numpy as np

from gsg_core.gaussians import object_extents
from gsg_core.mapping.mapper import MapState


def box_gap(lo1: np.ndarray, hi1: np.ndarray, lo2: np.ndarray, hi2: np.ndarray) -> float:
    """Euclidean distance between two axis-aligned boxes (0 when they overlap or touch)."""
    per_axis = np.maximum(np.maximum(lo1 - hi2, lo2 - hi1), 0.0)
    return float(np.linalg.norm(per_axis))


def merge_fragments(state: MapState, born: dict[int, tuple[int, float]], distance: float,
                    gap: float = 0.0) -> dict[int, tuple[int, float]]:  # fmt: skip
    """Merge objects started during the update that share a label and whose centres lie within
    ``distance`` of each other, or whose boxes are less than ``gap`` apart (0 = not used), into
    the one with the most Gaussians. A small new object that never reaches delta_pix rendered
    pixels is not associated and restarts every frame; a large one (a moved sofa) seen first by
    its far end, while its old self still takes the detections that overlap it, is started twice
    and grows from both pieces. Only new objects are touched (their Gaussians are relabelled,
    observations summed). Returns ``born`` for the surviving ids (earliest frame of each group)."""
    ids = [i for i in sorted(born) if i in state.objects]
    if (distance <= 0 and gap <= 0) or len(ids) < 2:
        return {i: born[i] for i in ids}
    info = {i: object_extents(state.gaussians, i) for i in ids}
    order = sorted(ids, key=lambda i: -info[i][3])

    def close(a: int, b: int) -> bool:
        (c1, lo1, hi1, _), (c2, lo2, hi2, _) = info[a], info[b]
        if not (np.all(np.isfinite(c1)) and np.all(np.isfinite(c2))):
            return False
        if float(np.linalg.norm(c1 - c2)) <= distance:
            return True
        return gap > 0 and box_gap(lo1, hi1, lo2, hi2) < gap

    out: dict[int, tuple[int, float]] = {}
    absorbed: set[int] = set()
    for rep in order:
        if rep in absorbed:
            continue
        out[rep] = born[rep]
        grown = True
        while grown:  # the merged box may now reach a further piece
            grown = False
            for other in order:
                if other == rep or other in absorbed or other in out:
                    continue
                if state.objects[other].label != state.objects[rep].label or not close(rep, other):
                    continue
                o, r = state.objects[other], state.objects[rep]
                state.gaussians.object_ids[state.gaussians.object_ids == other] = rep
                r.n_obs += o.n_obs
                r.label_counts.update(o.label_counts)
                state.objects.remove(other)
                absorbed.add(other)
                out[rep] = min(out[rep], born[other])
                info[rep] = object_extents(state.gaussians, rep)
                grown = True
    return out
