"""How much an update touched the objects it did not change (``gsg bench dynamic`` reports it)."""

from __future__ import annotations

import torch

from gsg_core.gaussians import PARAM_NAMES, Gaussians


def unaffected_report(
    loaded: Gaussians, final: Gaussians, frozen_rows: int, keep_ids: list[int]
) -> tuple[int, int]:
    """(objects of ``keep_ids`` whose loaded Gaussians differ in ``final``, Gaussians added to them).

    The loaded Gaussians of surviving objects are, in order, the first ``frozen_rows`` rows of
    ``final`` (deletions keep order; additions are appended); each object is compared parameter by
    parameter, exactly.
    """
    keep = torch.tensor(sorted(keep_ids), dtype=loaded.object_ids.dtype)
    a = loaded.select(torch.isin(loaded.object_ids, keep))
    head = final.select(torch.arange(min(frozen_rows, len(final))))
    b = head.select(torch.isin(head.object_ids, keep))
    changed = 0
    for oid in keep_ids:
        sa, sb = a.object_ids == oid, b.object_ids == oid
        if int(sa.sum()) != int(sb.sum()):
            changed += 1
            continue
        if any(not torch.equal(getattr(a, n)[sa], getattr(b, n)[sb]) for n in PARAM_NAMES):
            changed += 1
    tail_ids = final.object_ids[frozen_rows:]
    added = int(torch.isin(tail_ids, keep).sum())
    return changed, added
