"""The instance codebook: one RGB colour per object id, used as the Gaussians' instance feature e.

200 entries, index 0 = background (black). Which palette:
- entries 0..40 are ScanNet's NYU40 label palette (``create_color_palette`` in the ScanNet
  toolkit: black for "unlabeled", then the 40 class colours, mostly the tab20 colours);
- ScanNet200's own 200-class colour map is a hand-written table, not a rule, so entries 41..199 are
  generated here deterministically by greedy farthest-point sampling: from a 16x16x16 grid of RGB
  candidates, each new entry is the candidate farthest (Euclidean RGB) from every entry so far
  (ties: the lowest grid index), so all 200 colours stay far apart.

Object id k >= 1 uses entry 1 + (k - 1) mod 199, so ids beyond 199 wrap (ids are never reused, but a
map rarely holds 199 objects at once; two objects sharing a colour only weakens the feature loss).
Values are float32 in [0, 1].
"""

from __future__ import annotations

import numpy as np
import torch

SIZE = 200

_SCANNET_NYU40 = (
    (0, 0, 0), (174, 199, 232), (152, 223, 138), (31, 119, 180), (255, 187, 120),
    (188, 189, 34), (140, 86, 75), (255, 152, 150), (214, 39, 40), (197, 176, 213),
    (148, 103, 189), (196, 156, 148), (23, 190, 207), (178, 76, 76), (247, 182, 210),
    (66, 188, 102), (219, 219, 141), (140, 57, 197), (202, 185, 52), (51, 176, 203),
    (200, 54, 131), (92, 193, 61), (78, 71, 183), (172, 114, 82), (255, 127, 14),
    (91, 163, 138), (153, 98, 156), (140, 153, 101), (158, 218, 229), (100, 125, 154),
    (178, 127, 135), (120, 185, 128), (146, 111, 194), (44, 160, 44), (112, 128, 144),
    (96, 207, 209), (227, 119, 194), (213, 92, 176), (94, 106, 211), (82, 84, 163),
    (100, 85, 144),
)  # fmt: skip

_GRID = 16


def make_palette(size: int = SIZE) -> np.ndarray:
    """[size, 3] float32 palette in [0, 1] (see module docstring for the rule)."""
    chosen = np.array(_SCANNET_NYU40[:size], dtype=np.float64) / 255.0
    g = np.linspace(0.0, 1.0, _GRID)
    cand = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    # distance of every candidate to its nearest chosen colour, updated as entries are added
    d = np.sqrt(((cand[:, None, :] - chosen[None]) ** 2).sum(-1)).min(1)
    out = list(chosen)
    while len(out) < size:
        i = int(np.argmax(d))
        out.append(cand[i])
        d = np.minimum(d, np.sqrt(((cand - cand[i]) ** 2).sum(-1)))
    return np.stack(out).astype(np.float32)


PALETTE = make_palette()
"""[200, 3] float32, row 0 = background."""


def codebook_index(object_ids: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """Palette row of each object id: 0 -> 0, k >= 1 -> 1 + (k - 1) mod 199 (negative -> 0)."""
    if isinstance(object_ids, torch.Tensor):
        ids = object_ids.long()
        return torch.where(ids > 0, 1 + (ids - 1) % (SIZE - 1), torch.zeros_like(ids))
    ids = np.asarray(object_ids).astype(np.int64)
    return np.where(ids > 0, 1 + (ids - 1) % (SIZE - 1), 0)


def instance_feature(object_ids: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """Codebook colour of each id: [...] ids -> [..., 3] float32 (torch in, torch out)."""
    idx = codebook_index(object_ids)
    if isinstance(idx, torch.Tensor):
        return torch.from_numpy(PALETTE).to(idx.device)[idx]
    return PALETTE[idx]
