"""``synthetic`` source: procedural furnished rooms, rendered exactly by analytic ray casting.

The default frame source of ``gsg run`` and the ground truth of every benchmark. Frames carry the
true pose, the instance-id image and the labels; ``source.ground_truth()`` gives the objects, the
support relations, the labelled surface points and (for a changed scene) the true changes.

A scene is a (preset, seed). ``visit: after`` is the same room after the scripted edits
(``disappear``, ``relocate``, ``appear``, ``move_assets``, drawn from ``edit_seed``) seen along a
new trajectory; ``visit: both`` streams the first visit and then the second in one sequence.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal, Optional

import numpy as np

from gsg_core.errors import ConfigError
from gsg_core.ground_truth import (
    SceneGroundTruth,
    SceneObject,
    SemanticPoints,
    support_from_parents,
)
from gsg_core.types import Camera, Frame, PoseSource

log = logging.getLogger(__name__)


@dataclass
class SyntheticConfig:
    """Options of the ``synthetic`` source."""

    preset: Literal["small", "medium", "large"] = "medium"
    """Room size and number of objects (medium: 8-15 assets/standalone, 10-25 small objects)."""
    seed: int = 0
    """Scene seed: the same seed gives the same room, objects, textures and trajectory."""
    frames: int = 80
    """Frames per visit (one loop around the room)."""
    width: int = 320
    """Image width, pixels."""
    height: int = 240
    """Image height, pixels."""
    fx: Optional[float] = None
    """Focal length x in pixels (null = 0.85 x width, a 61 degree horizontal field of view)."""
    fy: Optional[float] = None
    """Focal length y in pixels (null = fx)."""
    fps: float = 30.0
    """Frame rate of the timestamps."""
    antialias: int = 3
    """Colour rays per pixel side (s x s, averaged as a camera pixel integrates light; depth and ids
    from the centre ray); 1 = one ray per pixel, which aliases edges and texture per view."""
    workers: int = 2
    """Frames rendered at once by a thread pool when the source is iterated (``frame(i)`` renders
    in the caller's thread); 1 = one after the other."""
    visit: Literal["before", "after", "both"] = "before"
    """before: the scene as built; after: edited, new trajectory; both: one after the other."""
    disappear: int = 0
    """Edits of the after visit: small objects removed."""
    relocate: int = 0
    """Edits: small objects moved to another asset (or elsewhere on the same one)."""
    appear: int = 0
    """Edits: new small objects."""
    move_assets: int = 0
    """Edits: assets moved along the walls together with what stands on them."""
    edit_seed: Optional[int] = None
    """Seed of the edits and of the second trajectory (null = seed + 1)."""
    depth_noise: bool = False
    """Add Gaussian depth noise with std depth_noise_base + depth_noise_quadratic x z^2."""
    depth_noise_base: float = 0.001
    """Depth noise std at zero range, metres."""
    depth_noise_quadratic: float = 0.0019
    """Depth noise growth, metres per metre^2."""
    depth_holes: bool = False
    """Invalidate depth (0) at grazing angles and beyond max_depth."""
    grazing_cos: float = 0.12
    """Holes where |cos| of the angle between ray and surface normal is below this."""
    max_depth: float = 5.5
    """Holes beyond this range, metres (with depth_holes)."""
    pose_noise: bool = False
    """Stream VIO-like drifting poses (pose_source odometry); the true pose stays in gt_pose."""
    pose_drift: float = 0.04
    """RMS translational drift over a visit, metres."""
    pose_drift_rot: float = 0.01
    """RMS rotational drift over a visit, radians."""
    pose_jitter: float = 0.002
    """Extra white position noise per frame, metres."""
    gt_point_spacing: float = 0.02
    """Spacing of the ground-truth semantic surface points, metres."""

    def __post_init__(self) -> None:
        if self.frames < 1 or self.width < 8 or self.height < 8:
            raise ConfigError(
                f"source: frames must be >= 1 and the image at least 8x8, got "
                f"{self.frames} frames of {self.width}x{self.height}"
            )
        for k in ("disappear", "relocate", "appear", "move_assets"):
            if getattr(self, k) < 0:
                raise ConfigError(f"source.{k}: must be >= 0, got {getattr(self, k)}")
        if self.workers < 1:
            raise ConfigError(f"source.workers: must be >= 1, got {self.workers}")
        if self.antialias < 1:
            raise ConfigError(f"source.antialias: must be >= 1, got {self.antialias}")
        if self.gt_point_spacing <= 0:
            raise ConfigError(f"source.gt_point_spacing: must be > 0, got {self.gt_point_spacing}")
        if not 0 < self.fps < float("inf"):
            raise ConfigError(f"source.fps: must be > 0, got {self.fps}")


@dataclass
class _Visit:
    scene: object  # layout.Scene
    poses: np.ndarray  # [N,4,4] true camera-to-world
    odometry: np.ndarray | None  # [N,4,4] perturbed, or None
    tag: int  # 0 before, 1 after


class SyntheticSource:
    """Streams the frames of one or two visits of a synthetic scene."""

    def __init__(self, cfg: SyntheticConfig) -> None:
        from gsg_plugins.sources.synthetic.edits import EditSpec, apply_edits
        from gsg_plugins.sources.synthetic.layout import build_scene
        from gsg_plugins.sources.synthetic.trajectory import loop_trajectory, vio_drift

        self.cfg = cfg
        if cfg.visit == "before" and (
            cfg.disappear or cfg.relocate or cfg.appear or cfg.move_assets
        ):
            log.debug(
                "synthetic: edits are set but visit is 'before'; they apply to visit after/both"
            )
        fx = cfg.fx if cfg.fx is not None else 0.85 * cfg.width
        fy = cfg.fy if cfg.fy is not None else fx
        self._camera = Camera(fx, fy, cfg.width / 2, cfg.height / 2, cfg.width, cfg.height)
        self.K = self._camera.K
        edit_seed = cfg.seed + 1 if cfg.edit_seed is None else cfg.edit_seed
        before = build_scene(cfg.preset, cfg.seed)
        self.scene_before = before
        self.changes = []
        visits = []
        if cfg.visit in ("before", "both"):
            poses = loop_trajectory(
                before.room.size, cfg.frames, np.random.default_rng([cfg.seed, 404])
            )
            visits.append((before, poses, 0, cfg.seed))
        if cfg.visit in ("after", "both"):
            spec = EditSpec(cfg.disappear, cfg.relocate, cfg.appear, cfg.move_assets, edit_seed)
            after, self.changes = apply_edits(before, spec)
            poses = loop_trajectory(
                after.room.size, cfg.frames, np.random.default_rng([edit_seed, 405]), reverse=True
            )
            visits.append((after, poses, 1, edit_seed))
        self.visits: list[_Visit] = []
        for scene, poses, tag, s in visits:
            odo = None
            if cfg.pose_noise:
                odo = vio_drift(
                    poses,
                    np.random.default_rng([s, 606, tag]),
                    cfg.pose_drift,
                    cfg.pose_drift_rot,
                    cfg.pose_jitter,
                )
            self.visits.append(_Visit(scene, poses, odo, tag))
        self._gt: SceneGroundTruth | None = None
        self._prims = [None] * len(self.visits)
        self._prims_lock = threading.Lock()

    # -- FrameSource -----------------------------------------------------------------------------
    @property
    def camera(self) -> Camera:
        return self._camera

    def __len__(self) -> int:
        return self.cfg.frames * len(self.visits)

    def __iter__(self) -> Iterator[Frame]:
        if self.cfg.workers == 1:
            for i in range(len(self)):
                yield self.frame(i)
            return
        # numpy and the noise kernel release the GIL, so frames render side by side; the pool's
        # threads inherit the priority of the thread that iterates (the mapper's read-ahead)
        with ThreadPoolExecutor(self.cfg.workers, thread_name_prefix="gsg-synthetic") as pool:
            pending: deque = deque()
            for i in range(len(self)):
                pending.append(pool.submit(self.frame, i))
                if len(pending) >= self.cfg.workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()

    @property
    def scene(self):
        """The scene of the last visit (what the ground truth describes)."""
        return self.visits[-1].scene

    def true_poses(self) -> np.ndarray:
        """[len, 4, 4] true camera-to-world poses of every frame."""
        return np.concatenate([v.poses for v in self.visits])

    def _visit_of(self, i: int) -> tuple[int, int]:
        if not 0 <= i < len(self):
            raise IndexError(f"synthetic: frame {i} out of range 0..{len(self) - 1}")
        return divmod(i, self.cfg.frames)

    def render(self, i: int):
        """The noise-free render (raycast.Shaded) of frame ``i``."""
        from gsg_plugins.sources.synthetic.raycast import render_frame

        vi, j = self._visit_of(i)
        v = self.visits[vi]
        with self._prims_lock:
            if self._prims[vi] is None:
                self._prims[vi] = (v.scene.primitives(), v.scene.lit_room())
            prims, room = self._prims[vi]
        cfg = self.cfg
        return render_frame(
            prims, room, v.scene.lighting, v.poses[j], self.K, cfg.width, cfg.height, cfg.antialias
        )

    def frame(self, i: int) -> Frame:
        """Frame ``i`` (random access; the same frame every time)."""
        cfg = self.cfg
        vi, j = self._visit_of(i)
        v = self.visits[vi]
        sh = self.render(i)
        depth = sh.depth
        if cfg.depth_noise or cfg.depth_holes:
            rng = np.random.default_rng([cfg.seed, 303, v.tag, j])
            depth = depth.copy()
            if cfg.depth_noise:
                sigma = (
                    cfg.depth_noise_base + cfg.depth_noise_quadratic * depth.astype(np.float64) ** 2
                )
                depth = (depth + rng.normal(size=depth.shape) * sigma).astype(np.float32)
            if cfg.depth_holes:
                depth[(sh.cos_incidence < cfg.grazing_cos) | (sh.depth > cfg.max_depth)] = 0.0
        true_pose = v.poses[j]
        if v.odometry is not None:
            pose, source = v.odometry[j], PoseSource.ODOMETRY
        else:
            pose, source = true_pose, PoseSource.GROUND_TRUTH
        labels = {o.id: o.label for o in v.scene.objects.values()}
        return Frame(
            index=i,
            timestamp=i / cfg.fps,
            rgb=sh.rgb,
            depth=depth,
            camera=self._camera,
            pose=pose.copy(),
            pose_source=source,
            gt_pose=true_pose.copy(),
            instance_ids=sh.ids,
            instance_labels=labels,
            name=f"synthetic {cfg.preset} seed {cfg.seed} visit {'after' if v.tag else 'before'} frame {j}",
        )

    # -- ground truth ----------------------------------------------------------------------------
    def ground_truth(self) -> SceneGroundTruth:
        """Objects, support relations, labelled surface points and changes of the (last) visit."""
        if self._gt is None:
            from gsg_plugins.sources.synthetic.edits import center_of
            from gsg_plugins.sources.synthetic.objects import CLASS_NAMES
            from gsg_plugins.sources.synthetic.points import semantic_points

            v = self.visits[-1]
            objects = []
            for o in sorted(v.scene.objects.values(), key=lambda o: o.id):
                lo, hi = o.bbox()
                objects.append(
                    SceneObject(o.id, o.label, o.category, o.parent, center_of(o), lo, hi)
                )
            pts, ids, labels = semantic_points(
                v.scene,
                v.poses[::2],
                self.K,
                self.cfg.width,
                self.cfg.height,
                self.cfg.gt_point_spacing,
                self.cfg.seed,
            )
            sem = SemanticPoints(pts, ids, labels, list(CLASS_NAMES))
            self._gt = SceneGroundTruth(
                objects, support_from_parents(objects), sem, list(self.changes)
            )
        return self._gt

