"""Core data types. Conventions (docs/conventions.md): OpenCV camera (x right, y down, z forward),
world z up, metres, poses camera-to-world 4x4.

Arrays handed between components are numpy on the data side (frames, detections) and torch on the
optimisation side (Gaussians, render outputs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from gsg_core.errors import ShapeError


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics in pixels, principal point in pixel coordinates (pixel centres at +0.5)."""

    fx: float
    """Focal length along x, pixels."""
    fy: float
    """Focal length along y, pixels."""
    cx: float
    """Principal point x, pixels."""
    cy: float
    """Principal point y, pixels."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ShapeError(f"camera {name} is not finite: {v}")
        if self.fx <= 0 or self.fy <= 0:
            raise ShapeError(
                f"camera focal lengths must be positive, got fx={self.fx}, fy={self.fy}"
            )
        if self.width <= 0 or self.height <= 0:
            raise ShapeError(f"camera size must be positive, got {self.width}x{self.height}")

    @property
    def K(self) -> np.ndarray:
        """[3,3] float64 intrinsic matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def resized(self, width: int, height: int) -> Camera:
        """The same camera for an image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Camera(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height)

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> Camera:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ShapeError(f"intrinsic matrix must be 3x3, got {K.shape}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height)


class PoseSource(str, Enum):
    """Where a frame's pose came from."""

    GROUND_TRUTH = "ground_truth"
    """Dataset trajectory treated as exact (mocap, SLAM ground truth, synthetic)."""
    ODOMETRY = "odometry"
    """An initial estimate (VIO, wheel odometry, perturbed synthetic) to be refined by tracking."""
    ESTIMATED = "estimated"
    """Estimated by gsg's tracker."""
    NONE = "none"
    """No pose: the tracker must estimate it."""


def check_pose(pose: np.ndarray, what: str = "pose", tol: float = 1e-3) -> np.ndarray:
    """Validate a 4x4 rigid transform and return it as float64. Raises ShapeError naming ``what``."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ShapeError(f"{what}: expected a 4x4 matrix, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ShapeError(f"{what}: contains NaN or inf")
    R = pose[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > tol or abs(np.linalg.det(R) - 1.0) > tol:
        raise ShapeError(f"{what}: rotation part is not orthonormal with det +1")
    if np.abs(pose[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > tol:
        raise ShapeError(f"{what}: last row must be [0 0 0 1], got {pose[3].tolist()}")
    return pose


@dataclass
class Frame:
    """One RGB-D observation.

    rgb:   [H,W,3] uint8
    depth: [H,W] float32 metres, 0 = invalid
    pose:  [4,4] float64 camera-to-world, or None when the source has none
    gt_pose: [4,4] true camera-to-world where known (synthetic, datasets with ground truth)
    instance_ids: [H,W] int32 ground-truth object ids (0 = room / background), or None
    """

    index: int
    """Position in the stream (after stride/start), 0-based."""
    timestamp: float
    """Seconds."""
    rgb: np.ndarray
    depth: np.ndarray
    camera: Camera
    pose: np.ndarray | None = None
    pose_source: PoseSource = PoseSource.NONE
    gt_pose: np.ndarray | None = None
    instance_ids: np.ndarray | None = None
    instance_labels: dict[int, str] | None = None
    """Label of each ground-truth id in ``instance_ids`` (for the oracle detector)."""
    name: str = ""
    """Where it came from (file path or topic), for error messages."""

    def __post_init__(self) -> None:
        where = f"frame {self.index}" + (f" ({self.name})" if self.name else "")
        h, w = self.camera.height, self.camera.width
        if self.rgb.dtype != np.uint8 or self.rgb.shape != (h, w, 3):
            raise ShapeError(
                f"{where}: rgb must be uint8 [{h},{w},3], got {self.rgb.dtype} {list(self.rgb.shape)}"
            )
        if self.depth.shape != (h, w):
            raise ShapeError(f"{where}: depth must be [{h},{w}], got {list(self.depth.shape)}")
        if self.depth.dtype != np.float32:
            self.depth = self.depth.astype(np.float32)
        if not np.all(np.isfinite(self.depth)):
            self.depth = np.where(np.isfinite(self.depth), self.depth, 0.0).astype(np.float32)
        if self.pose is not None:
            self.pose = check_pose(self.pose, f"{where}: pose")
        if self.gt_pose is not None:
            self.gt_pose = check_pose(self.gt_pose, f"{where}: gt_pose")
        if self.instance_ids is not None and self.instance_ids.shape != (h, w):
            raise ShapeError(
                f"{where}: instance_ids must be [{h},{w}], got {list(self.instance_ids.shape)}"
            )
        self.pose_source = PoseSource(self.pose_source)


@dataclass
class Detection:
    """One detected object in one frame.

    box:     [4] float32 x0, y0, x1, y1 in pixels (x1, y1 exclusive)
    mask:    [H,W] bool, or None until a segmenter fills it
    feature: [D] float32, L2-normalised, or None until an embedder fills it
    """

    box: np.ndarray
    label: str
    score: float
    mask: np.ndarray | None = None
    feature: np.ndarray | None = None
    extras: dict[str, float] = field(default_factory=dict)
    """Numeric side information a plugin wants to log (never read by the core)."""

    def __post_init__(self) -> None:
        self.box = np.asarray(self.box, dtype=np.float32).reshape(-1)
        if self.box.shape != (4,):
            raise ShapeError(
                f"detection '{self.label}': box must have 4 numbers, got {self.box.shape}"
            )
        if self.mask is not None and (self.mask.ndim != 2):
            raise ShapeError(f"detection '{self.label}': mask must be [H,W], got {self.mask.shape}")
        if self.mask is not None and self.mask.dtype != bool:
            self.mask = self.mask.astype(bool)
        if self.feature is not None:
            self.feature = np.asarray(self.feature, dtype=np.float32).reshape(-1)
