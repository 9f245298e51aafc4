"""Keyframes: which frames of a stream are mapped, the stored views the mapping optimisation
revisits, and their selection.

Which frames are mapped (``mapping.frames: keyframes``; :class:`MappingGate`): every frame is
tracked, and a frame is mapped when, against the last mapped frame,

- the camera centre moved more than ``keyframe_translation`` metres, or
- the camera turned more than ``keyframe_rotation`` degrees (angle of the relative rotation), or
- less than ``keyframe_overlap`` of the frame's back-projected depth grid (see :func:`overlap`)
  lands inside the last mapped view, in front of it (occlusion is not tested), or
- ``keyframe_max_gap`` frames have passed since it (a still camera in a changing room),

and the first frame is always mapped. Each test with threshold 0 is off.

A stored keyframe is added every n-th mapped frame. For each new frame, the m keyframes to optimise with
are chosen by overlap with the current view and recency: the most recent keyframe always (it holds
the freshest geometry near the current one), the other m - 1 by decreasing overlap, where overlap =
fraction of the current frame's back-projected depth points (a subsampled grid) that land inside
the keyframe's image in front of its camera. Keyframes with no overlap are never chosen.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsg_core.errors import MapFormatError, ShapeError
from gsg_core.geometry import pose_error
from gsg_core.types import Camera


@dataclass
class Keyframe:
    """One stored view.

    rgb:        [H,W,3] uint8
    depth:      [H,W] float32 metres, 0 = invalid
    pose:       [4,4] float64 camera-to-world
    object_ids: [H,W] int32 target instance image: the map object id of the detection covering
                each pixel (0 = background), painted into the instance-feature target
    """

    index: int
    rgb: np.ndarray
    depth: np.ndarray
    pose: np.ndarray
    object_ids: np.ndarray
    camera: Camera


def backproject_grid(
    depth: np.ndarray, camera: Camera, pose: np.ndarray, step: int = 8
) -> np.ndarray:
    """[M,3] world points of every ``step``-th pixel with valid depth."""
    v, u = np.mgrid[0 : depth.shape[0] : step, 0 : depth.shape[1] : step]
    z = depth[v, u]
    ok = z > 0
    u, v, z = u[ok] + 0.5, v[ok] + 0.5, z[ok].astype(np.float64)
    pc = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], -1)
    return pc @ pose[:3, :3].T + pose[:3, 3]


def overlap(points_w: np.ndarray, kf: Keyframe) -> float:
    """Fraction of ``points_w`` [M,3] that project inside ``kf``'s image, in front of it."""
    return view_overlap(points_w, kf.pose, kf.camera)


def view_overlap(points_w: np.ndarray, pose: np.ndarray, camera: Camera) -> float:
    """Fraction of ``points_w`` [M,3] that project inside the image of ``camera`` at ``pose``
    ([4,4] camera-to-world), in front of it; 0 for no points."""
    if len(points_w) == 0:
        return 0.0
    R, t = pose[:3, :3], pose[:3, 3]
    pc = (points_w - t) @ R  # world -> camera: R^T (p - t)
    z = pc[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u = camera.fx * pc[:, 0] / zs + camera.cx
    v = camera.fy * pc[:, 1] / zs + camera.cy
    inside = front & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    return float(inside.mean())


def pose_change(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(distance between the camera centres, metres; angle of the relative rotation, degrees)
    of two [4,4] camera-to-world poses."""
    dist, angle = pose_error(a, b)
    return dist, math.degrees(angle)


@dataclass(frozen=True)
class GateRule:
    """Thresholds of :class:`MappingGate` (module docstring); 0 switches a test off."""

    translation: float
    """Metres the camera centre moves."""
    rotation: float
    """Degrees the camera turns."""
    overlap: float
    """Map when the overlap with the last mapped view is below this fraction."""
    max_gap: int
    """Map at least every this many frames."""


class MappingGate:
    """Decides frame by frame whether a tracked frame is mapped (rule in the module docstring).

    ``decide`` says why a frame is mapped (``"first"``, ``"moved"``, ``"turned"``, ``"overlap"``,
    ``"gap"``) or None; ``mapped`` records a frame that was. With ``rule`` None every frame is
    mapped (``"all"``)."""

    def __init__(self, rule: GateRule | None) -> None:
        self.rule = rule
        self.last: tuple[int, np.ndarray, Camera] | None = None
        """(frame index, pose, camera) of the last mapped frame."""
        self.reasons: dict[str, int] = {}
        """How many frames were mapped for each reason."""

    def decide(self, index: int, pose: np.ndarray, depth: np.ndarray,
               camera: Camera) -> str | None:  # fmt: skip
        """Why frame ``index`` seen from ``pose`` ([4,4] camera-to-world) with ``depth`` ([H,W]
        metres, 0 = invalid) is mapped, or None when it is only tracked."""
        r = self.rule
        if r is None:
            return "all"
        if self.last is None:
            return "first"
        last_index, last_pose, last_cam = self.last
        dist, angle = pose_change(last_pose, pose)
        if r.translation > 0 and dist > r.translation:
            return "moved"
        if r.rotation > 0 and angle > r.rotation:
            return "turned"
        if r.overlap > 0:
            pts = backproject_grid(depth, camera, np.asarray(pose, np.float64))
            if len(pts) and view_overlap(pts, last_pose, last_cam) < r.overlap:
                return "overlap"
        if r.max_gap > 0 and index - last_index >= r.max_gap:
            return "gap"
        return None

    def mapped(self, index: int, pose: np.ndarray, camera: Camera, reason: str) -> None:
        """Record that frame ``index`` was mapped from ``pose`` (for ``reason``)."""
        self.last = (index, np.asarray(pose, np.float64).copy(), camera)
        self.reasons[reason] = self.reasons.get(reason, 0) + 1


def select_keyframes(
    keyframes: list[Keyframe], depth: np.ndarray, camera: Camera, pose: np.ndarray, m: int
) -> list[Keyframe]:
    """Up to ``m`` keyframes for the current view (rule in the module docstring)."""
    if m <= 0 or not keyframes:
        return []
    if depth.shape != (camera.height, camera.width):
        raise ShapeError(f"select_keyframes: depth {depth.shape} does not match the camera")
    pts = backproject_grid(depth, camera, pose)
    chosen = [keyframes[-1]]
    scored = [(overlap(pts, kf), -i, kf) for i, kf in enumerate(keyframes[:-1])]
    scored = [s for s in scored if s[0] > 0]
    scored.sort(key=lambda s: (s[0], s[1]), reverse=True)
    chosen += [kf for _, _, kf in scored[: m - 1]]
    return chosen


def keyframes_to_arrays(keyframes: list[Keyframe]) -> dict[str, np.ndarray]:
    """Stack keyframes (one camera) into arrays for an .npz file."""
    if not keyframes:
        return {}
    cam = keyframes[0].camera
    return {
        "index": np.array([k.index for k in keyframes], dtype=np.int64),
        "rgb": np.stack([k.rgb for k in keyframes]).astype(np.uint8),
        "depth": np.stack([k.depth for k in keyframes]).astype(np.float32),
        "pose": np.stack([k.pose for k in keyframes]).astype(np.float64),
        "object_ids": np.stack([k.object_ids for k in keyframes]).astype(np.int32),
        "camera": np.array(
            [cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height], dtype=np.float64
        ),
    }


def keyframes_from_arrays(
    arrays: dict[str, np.ndarray], where: str = "keyframes"
) -> list[Keyframe]:
    """Inverse of :func:`keyframes_to_arrays`; ShapeError naming ``where`` on inconsistent arrays."""
    if not arrays:
        return []
    need = ("index", "rgb", "depth", "pose", "object_ids", "camera")
    missing = [k for k in need if k not in arrays]
    if missing:
        raise ShapeError(f"{where}: arrays missing: {', '.join(missing)}")
    cam_vals = np.asarray(arrays["camera"])
    if (
        cam_vals.shape != (6,)
        or cam_vals.dtype.kind not in "fiu"
        or not np.isfinite(cam_vals).all()
    ):
        raise ShapeError(f"{where}: camera must be 6 finite numbers (fx fy cx cy width height), "
                         f"got shape {cam_vals.shape} {cam_vals.dtype}")  # fmt: skip
    fx, fy, cx, cy, w, h = (float(x) for x in cam_vals)
    cam = Camera(fx, fy, cx, cy, int(w), int(h))
    if arrays["index"].ndim != 1 or arrays["index"].dtype.kind not in "iu":
        raise ShapeError(f"{where}: index must be a 1-D integer array, got {arrays['index'].dtype}")
    k = len(arrays["index"])
    shapes = {"rgb": (k, cam.height, cam.width, 3), "depth": (k, cam.height, cam.width),
              "pose": (k, 4, 4), "object_ids": (k, cam.height, cam.width)}  # fmt: skip
    for name, shape in shapes.items():
        if arrays[name].shape != shape:
            raise ShapeError(f"{where}: {name} has shape {arrays[name].shape}, expected {shape}")
    return [
        Keyframe(
            int(arrays["index"][i]),
            arrays["rgb"][i],
            arrays["depth"][i],
            arrays["pose"][i],
            arrays["object_ids"][i],
            cam,
        )  # fmt: skip
        for i in range(k)
    ]


NPZ_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
"""First bytes of a zip archive (with members, empty): what numpy's .npz files are."""


def read_keyframes(path: str | Path) -> list[Keyframe]:
    """Keyframes from an .npz written with :func:`keyframes_to_arrays`. A file that is not such an
    archive (or whose arrays do not fit together) is a MapFormatError naming it; arrays of Python
    objects are never loaded."""
    path = Path(path)
    bad = f"{path}: not a valid keyframes file (a map's keyframes.npz"
    try:
        with open(path, "rb") as f:
            head = f.read(4)
        if head not in NPZ_MAGIC:
            raise MapFormatError(f"{bad} is a zip archive of arrays; this one is not)")
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except MapFormatError:
        raise
    except OSError as exc:
        raise MapFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        why = "it holds arrays of Python objects" if "pickle" in str(exc) else str(exc)
        raise MapFormatError(f"{bad}: {why})") from None
    try:
        return keyframes_from_arrays(arrays, str(path))
    except ShapeError as exc:
        raise MapFormatError(str(exc)) from None
