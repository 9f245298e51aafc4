"""Feature-driven object membership: a Gaussian's object id follows its optimised instance feature.

Every Gaussian carries an object id (fixed when it is seeded, from the detection covering its
pixel) and a 3-d instance feature that starts at the codebook colour of that id
(gsg_core.codebook) and is then optimised by the feature loss against the target instance images
of every view it is optimised in. A Gaussian seeded with the wrong id (a dilated mask that reached
onto the wall behind an object, one half of a split detection, a neighbour merged into one
detection) keeps that id, but views whose masks are right pull its feature towards the colour of
the object it belongs to. The rule:

- at each check, a Gaussian's candidates are the objects of the views it was optimised against
  (the ids present in their target instance images, background 0 among them);
- it *disagrees* when a candidate c other than its own object o is closer to its feature f than
  o is by ``margin``: ``|f - e_o| - |f - e_c| >= margin`` (RGB distance, codes in [0, 1]^3).
  Two codes closer together than ``margin`` never exchange Gaussians (the triangle inequality
  bounds the left side by ``|e_o - e_c|``): the palette has near-equal entries (ids 1 and 28 are
  0.10 apart, 5 and 18 0.09), between which the feature cannot tell; or it disagrees when neither
  its own code nor any candidate's is within ``match_radius`` of f (it matches no object);
- a Gaussian that disagrees at ``patience`` consecutive checks changes object to the nearest
  candidate, or, when it matches no object, is pruned; one agreeing check resets the count
  (hysteresis: a feature wavering near the bisector does not flip back and forth).

``membership_step`` is the rule on arrays; ``MembershipTracker`` keeps the per-Gaussian counts
between the mapper's frames (aligned with the map's rows) and removes objects that lose their
last Gaussian to the rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from gsg_core.codebook import instance_feature
from gsg_core.errors import ConfigError, ShapeError
from gsg_core.gaussians import Gaussians, ObjectTable


@dataclass
class MembershipConfig:
    """Feature-driven membership (module gsg_core.mapping.membership; gsg, not in the paper)."""

    enabled: bool = False
    """Apply the rule after every frame's optimisation."""
    margin: float = 0.1
    """Another object's code must be closer to the feature than the own code by this much (RGB
    distance, codes in [0, 1]^3)."""
    patience: int = 3
    """Consecutive disagreeing checks before a Gaussian changes object or is pruned (>= 1)."""
    match_radius: float = 0.0
    """A feature farther than this (RGB distance, codes in [0, 1]^3) from every candidate code
    and its own matches no object and counts towards pruning; 0 = never prune by the rule."""

    def __post_init__(self) -> None:
        if not self.margin > 0 or not np.isfinite(self.margin):
            raise ConfigError(f"mapping.membership.margin must be > 0, got {self.margin}")
        if self.patience < 1:
            raise ConfigError(f"mapping.membership.patience must be >= 1, got {self.patience}")
        if not self.match_radius >= 0:
            raise ConfigError(
                f"mapping.membership.match_radius must be >= 0, got {self.match_radius}"
            )


@dataclass
class MembershipResult:
    """What one check decided, row by row of its input."""

    object_ids: torch.Tensor
    """[N] int64 the new object ids (unchanged where nothing was decided)."""
    streak: torch.Tensor
    """[N] int32 consecutive disagreeing checks so far (0 after a change or an agreement)."""
    prune: torch.Tensor
    """[N] bool Gaussians that matched no object for ``patience`` checks."""


def membership_step(
    features: torch.Tensor,
    object_ids: torch.Tensor,
    streak: torch.Tensor,
    candidate_ids: torch.Tensor,
    *,
    margin: float,
    patience: int,
    match_radius: float = 0.0,
) -> MembershipResult:
    """One check of the rule (module docstring) for N Gaussians.

    features [N,3] float (optimised instance features); object_ids [N] int64 (current ids);
    streak [N] int (disagreeing checks so far); candidate_ids [K] int64 (objects of the checked
    views, duplicates allowed; a Gaussian's own id is always a candidate of its own). Pure: the
    inputs are not modified.
    """
    n = features.shape[0]
    if features.ndim != 2 or features.shape[1] != 3 or object_ids.shape != (n,) or (
        streak.shape != (n,)
    ):
        raise ShapeError(
            f"membership_step: features {list(features.shape)}, object_ids "
            f"{list(object_ids.shape)}, streak {list(streak.shape)}; expected [N,3], [N], [N]"
        )
    ids = object_ids.long()
    cand = torch.unique(candidate_ids.long().reshape(-1))
    if n == 0 or cand.numel() == 0:
        return MembershipResult(ids.clone(), torch.zeros(n, dtype=torch.int32),
                                torch.zeros(n, dtype=torch.bool))  # fmt: skip
    f = features.detach().float()
    codes = instance_feature(cand).float().to(f.device)  # [K,3]
    own = instance_feature(ids).float().to(f.device)  # [N,3]
    d_c = torch.cdist(f, codes)  # [N,K]
    d_c[cand[None, :] == ids[:, None]] = float("inf")  # the own object is scored by d_own
    d_own = (f - own).norm(dim=1)  # [N]
    best_d, best_k = d_c.min(dim=1)
    best = cand[best_k]
    moves = torch.isfinite(best_d) & (d_own - best_d >= margin)
    lost = torch.zeros(n, dtype=torch.bool, device=f.device)
    if match_radius > 0:
        lost = (torch.minimum(best_d, d_own) > match_radius)
    disagree = moves | lost
    new_streak = torch.where(disagree, streak.to(torch.int32) + 1, torch.zeros_like(streak,
                             dtype=torch.int32))  # fmt: skip
    due = new_streak >= patience
    prune = due & lost
    change = due & moves & ~lost
    new_ids = torch.where(change, best, ids)
    new_streak = torch.where(due, torch.zeros_like(new_streak), new_streak)
    return MembershipResult(new_ids, new_streak, prune)


@dataclass
class MembershipTracker:
    """The per-Gaussian disagreement counts between the mapper's checks.

    ``streak`` is aligned with the map's rows as this tracker left them; Gaussians appended
    since (densification) start at 0, and if the rows before them are not the ones it left (the
    change detector removed some, or another map was loaded) every count starts again at 0.
    The counts are not saved with a map: a resumed run starts them at 0.
    """

    streak: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int32))
    ids: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))
    """Object ids of the rows when the counts were left (the alignment check)."""
    changed: int = 0
    """Gaussians that changed object over the tracker's life."""
    pruned: int = 0
    """Gaussians the rule pruned over the tracker's life."""

    def _aligned(self, object_ids: torch.Tensor) -> torch.Tensor:
        n, m = object_ids.shape[0], self.ids.shape[0]
        if m <= n and torch.equal(object_ids[:m].cpu(), self.ids):
            return torch.cat([self.streak, torch.zeros(n - m, dtype=torch.int32)])
        return torch.zeros(n, dtype=torch.int32)

    def update(
        self,
        gaussians: Gaussians,
        objects: ObjectTable,
        keep: torch.Tensor,
        rows: torch.Tensor,
        label_images: list[np.ndarray],
        cfg: MembershipConfig,
    ) -> tuple[Gaussians, torch.Tensor]:
        """Check ``rows`` ([M] int64 row indices, the Gaussians just optimised) against the
        objects of ``label_images`` ([H,W] object-id images of the optimised views); ``keep``
        [N] bool is the mapper's own prune result. Returns the Gaussians with the new ids and
        ``keep`` with the rule's prunes removed; objects left with no Gaussian by a change are
        removed from ``objects``; the counts follow the returned ``keep``."""
        if not cfg.enabled:
            self.streak, self.ids = self.streak[:0], self.ids[:0]
            return gaussians, keep
        streak = self._aligned(gaussians.object_ids)
        ids = gaussians.object_ids.clone()
        keep = keep.clone()
        if len(rows) and label_images:
            cand = torch.from_numpy(np.unique(np.concatenate([np.unique(m) for m in label_images])))
            cand = cand[cand >= 0]
            res = membership_step(gaussians.features[rows], ids[rows], streak[rows], cand,
                                  margin=cfg.margin, patience=cfg.patience,
                                  match_radius=cfg.match_radius)  # fmt: skip
            before = ids[rows]
            ids[rows] = res.object_ids
            streak[rows] = res.streak
            keep[rows] &= ~res.prune
            moved_from = torch.unique(before[res.object_ids != before])
            self.changed += int((res.object_ids != before).sum())
            self.pruned += int(res.prune.sum())
            if len(moved_from):
                remaining = torch.unique(ids[keep])
                for oid in moved_from.tolist():
                    if oid > 0 and oid in objects and not bool((remaining == oid).any()):
                        objects.remove(oid)
            gaussians = Gaussians(gaussians.means, gaussians.log_radii, gaussians.opacity_logits,
                                  gaussians.colors, gaussians.features, ids)  # fmt: skip
        self.streak, self.ids = streak[keep], ids[keep].cpu()
        return gaussians, keep
