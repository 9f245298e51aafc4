"""Regenerate docs/images/synthetic_*.png (run from the repository root):

python docs/images/make_synthetic_figure.py
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from gsg_core.io.synth import make_source

OUT = Path(__file__).resolve().parent


def colour_ids(ids: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(7)
    pal = rng.integers(40, 256, (int(ids.max()) + 1, 3)).astype(np.uint8)
    pal[0] = (30, 30, 30)
    return pal[ids]


def colour_depth(depth: np.ndarray, near: float = 0.5, far: float = 4.5) -> np.ndarray:
    d = np.clip((depth - near) / (far - near) * 255, 0, 255).astype(np.uint8)
    return cv2.applyColorMap(d, cv2.COLORMAP_VIRIDIS)[:, :, ::-1]


def main() -> None:
    src = make_source({"preset": "medium", "seed": 0, "frames": 80})
    # the two frames that show the most objects (views across the room)
    counts = [len(np.unique(src.render(i).ids)) for i in range(0, len(src), 2)]
    best = [2 * int(k) for k in np.argsort(counts)[::-1]]
    picks = [best[0], next(b for b in best if abs(b - best[0]) > 20)]
    panels = []
    for i in sorted(picks):
        f = src.frame(i)
        panels.append(np.concatenate([f.rgb, colour_depth(f.depth), colour_ids(f.instance_ids)], 1))
    cv2.imwrite(str(OUT / "synthetic_frame.png"), np.concatenate(panels, 0)[:, :, ::-1])
    after = make_source(
        {
            "preset": "medium",
            "seed": 0,
            "frames": 80,
            "visit": "after",
            "disappear": 3,
            "relocate": 3,
            "appear": 2,
            "move_assets": 1,
        }
    )
    # the edited room rendered from the same poses as the first visit
    from gsg_plugins.sources.synthetic.raycast import cast, shade

    prims, room = after.scene.primitives(), after.scene.lit_room()
    strip = []
    for i in sorted(picks):
        T = src.true_poses()[i]
        rc = cast(prims, room, T, src.K, src.camera.width, src.camera.height)
        strip.append(
            np.concatenate([src.frame(i).rgb, shade(rc, prims, room, after.scene.lighting).rgb], 1)
        )
    cv2.imwrite(str(OUT / "synthetic_before_after.png"), np.concatenate(strip, 0)[:, :, ::-1])


if __name__ == "__main__":
    main()
