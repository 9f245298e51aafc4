"""The Gaussian map: a struct of tensors, plus the object table that names its object ids.

Gaussians are isotropic. Parameters are stored unconstrained where the optimiser works on them:

    means          [N,3] float32 world coordinates, metres
    log_radii      [N]   float32 log of the world-space standard deviation, metres
    opacity_logits [N]   float32 logit of opacity (opacity = sigmoid)
    colors         [N,3] float32 RGB in [0,1] (not clamped during optimisation)
    features       [N,3] float32 instance feature (the codebook colour of the object id)
    object_ids     [N]   int64 object id, 0 = background / room
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import torch

from gsg_core.errors import ShapeError

PARAM_NAMES = ("means", "log_radii", "opacity_logits", "colors", "features")


@dataclass
class Gaussians:
    """A set of isotropic Gaussians (see module docstring for shapes)."""

    means: torch.Tensor
    log_radii: torch.Tensor
    opacity_logits: torch.Tensor
    colors: torch.Tensor
    features: torch.Tensor
    object_ids: torch.Tensor

    def __post_init__(self) -> None:
        n = self.means.shape[0] if self.means.ndim == 2 else -1
        expect = {
            "means": (n, 3),
            "log_radii": (n,),
            "opacity_logits": (n,),
            "colors": (n, 3),
            "features": (n, 3),
            "object_ids": (n,),
        }
        for name, shape in expect.items():
            t = getattr(self, name)
            if tuple(t.shape) != shape or n < 0:
                raise ShapeError(
                    f"Gaussians.{name}: expected shape {list(shape)}, got {list(t.shape)}"
                )

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @classmethod
    def empty(cls, device: torch.device | str = "cpu") -> Gaussians:
        z = lambda *s: torch.zeros(*s, dtype=torch.float32, device=device)  # noqa: E731
        return cls(
            z(0, 3), z(0), z(0), z(0, 3), z(0, 3), torch.zeros(0, dtype=torch.int64, device=device)
        )

    @property
    def radii(self) -> torch.Tensor:
        """[N] world-space standard deviation, metres."""
        return self.log_radii.exp()

    @property
    def opacities(self) -> torch.Tensor:
        """[N] opacity in (0, 1)."""
        return torch.sigmoid(self.opacity_logits)

    def select(self, keep: torch.Tensor) -> Gaussians:
        """A new Gaussians holding rows where ``keep`` ([N] bool or index tensor) selects."""
        return Gaussians(*(getattr(self, n)[keep] for n in (*PARAM_NAMES, "object_ids")))

    def cat(self, other: Gaussians) -> Gaussians:
        return Gaussians(
            *(
                torch.cat([getattr(self, n), getattr(other, n)])
                for n in (*PARAM_NAMES, "object_ids")
            )
        )

    def detach(self) -> Gaussians:
        return Gaussians(*(getattr(self, n).detach() for n in (*PARAM_NAMES, "object_ids")))

    def to(self, device: torch.device | str) -> Gaussians:
        return Gaussians(*(getattr(self, n).to(device) for n in (*PARAM_NAMES, "object_ids")))


@dataclass
class MapObject:
    """One object instance of the map.

    feature: [D] float32, L2-normalised running mean of the detections' features
    """

    id: int
    feature: np.ndarray
    n_obs: int = 1
    label_counts: Counter = field(default_factory=Counter)
    category: str | None = None
    """Asset | Ordinary | Standalone, set by the LLM classifier plugin."""
    name: str | None = None
    """Name chosen by the classifier (defaults to the most frequent label)."""

    @property
    def label(self) -> str:
        """The most frequent label (ties: the one seen first)."""
        if not self.label_counts:
            return "unknown"
        return max(self.label_counts.items(), key=lambda kv: kv[1])[0]

    def fuse(self, feature: np.ndarray | None, label: str) -> None:
        """Running-mean fusion f = (n f + f_i)/(n + 1), then renormalise; count the label."""
        if feature is not None:
            f = (self.n_obs * self.feature + np.asarray(feature, dtype=np.float32)) / (
                self.n_obs + 1
            )
            norm = float(np.linalg.norm(f))
            self.feature = (f / norm if norm > 0 else f).astype(np.float32)
        self.n_obs += 1
        self.label_counts[label] += 1


@dataclass
class ObjectTable:
    """All objects of the map by id. Id 0 is reserved for the background / room."""

    objects: dict[int, MapObject] = field(default_factory=dict)
    next_id: int = 1
    feature_dim: int = 0

    def __len__(self) -> int:
        return len(self.objects)

    def __iter__(self):
        return iter(self.objects.values())

    def __contains__(self, obj_id: int) -> bool:
        return obj_id in self.objects

    def __getitem__(self, obj_id: int) -> MapObject:
        return self.objects[obj_id]

    def ids(self) -> list[int]:
        return sorted(self.objects)

    def new_object(self, feature: np.ndarray | None, label: str) -> MapObject:
        """Start a new object with one observation."""
        if feature is None:
            feature = np.zeros(self.feature_dim, dtype=np.float32)
        feature = np.asarray(feature, dtype=np.float32)
        if self.feature_dim == 0:
            self.feature_dim = int(feature.shape[0])
        elif feature.shape != (self.feature_dim,):
            raise ShapeError(
                f"object feature must have {self.feature_dim} dims, got {feature.shape}"
            )
        obj = MapObject(id=self.next_id, feature=feature, n_obs=1, label_counts=Counter({label: 1}))
        self.objects[obj.id] = obj
        self.next_id += 1
        return obj

    def remove(self, obj_id: int) -> MapObject:
        return self.objects.pop(obj_id)

    def feature_matrix(self, ids: list[int] | None = None) -> np.ndarray:
        """[K, D] features of ``ids`` (default: all, sorted by id)."""
        ids = self.ids() if ids is None else ids
        if not ids:
            return np.zeros((0, self.feature_dim), dtype=np.float32)
        return np.stack([self.objects[i].feature for i in ids]).astype(np.float32)


def _weighted_colours(gaussians: Gaussians, obj_id: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(colours [n,3] clamped to [0,1], opacities [n]) of one object's Gaussians, float64; None
    when it has none."""
    sel = gaussians.object_ids == obj_id
    if not bool(sel.any()):
        return None
    c = gaussians.colors[sel].detach().cpu().double().clamp(0, 1).numpy()
    return c, gaussians.opacities[sel].detach().cpu().double().numpy()


def object_color(gaussians: Gaussians, obj_id: int) -> np.ndarray | None:
    """Opacity-weighted mean colour [3] of one object's Gaussians (None when it has none)."""
    cw = _weighted_colours(gaussians, obj_id)
    if cw is None:
        return None
    c, w = cw
    return (c * w[:, None]).sum(0) / max(float(w.sum()), 1e-12)


def object_chroma_histogram(gaussians: Gaussians, obj_id: int, bins: int = 8) -> np.ndarray | None:
    """Opacity-weighted histogram [bins*bins] (sums to 1) of one object's Gaussian colours over the
    chromaticity plane (r, g) / (r + g + b); None when it has no Gaussians. Where the mean colour
    of two objects agrees, their mix of colours (a two-tone book) may not."""
    cw = _weighted_colours(gaussians, obj_id)
    if cw is None:
        return None
    c, w = cw
    ch = c[:, :2] / np.maximum(c.sum(1, keepdims=True), 1e-6)
    h, _, _ = np.histogram2d(ch[:, 0], ch[:, 1], bins=bins, range=[[0, 1], [0, 1]], weights=w)
    return (h / max(float(h.sum()), 1e-12)).ravel()


def object_brightness(gaussians: Gaussians, obj_id: int) -> float | None:
    """Opacity-weighted median of mean(r, g, b) over one object's Gaussians (None without any)."""
    cw = _weighted_colours(gaussians, obj_id)
    if cw is None:
        return None
    c, w = cw
    b = c.mean(1)
    order = np.argsort(b)
    cum = np.cumsum(w[order])
    return float(b[order][np.searchsorted(cum, 0.5 * cum[-1])])


def object_extents(
    gaussians: Gaussians, obj_id: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(center [3], bbox_min [3], bbox_max [3], n_gaussians) of one object's Gaussians.

    The box spans the 2nd..98th percentile of the Gaussian centres per axis (min/max below 10), so
    that a few stray Gaussians do not inflate it, and the centre is the box's centre: the usual
    meaning of an object's centre, and unlike the mean of the Gaussians not pulled towards the
    densely mapped side of a partly seen object (a sofa's mean lay 0.4 m from its middle).
    """
    sel = gaussians.object_ids == obj_id
    n = int(sel.sum())
    if n == 0:
        nan = np.full(3, np.nan)
        return nan, nan, nan, 0
    pts = gaussians.means[sel].detach().cpu().double().numpy()
    lo, hi = np.percentile(pts, [2.0, 98.0], axis=0) if n >= 10 else (pts.min(0), pts.max(0))
    return (lo + hi) / 2, lo, hi, n
