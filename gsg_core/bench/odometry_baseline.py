"""A frame-to-frame RGB-D odometry baseline for ``gsg bench real``, on Open3D (optional).

Three estimators of the motion between consecutive frames, each chained from the first frame's
true pose into a trajectory:

- ``color``: ``open3d.pipelines.odometry.compute_rgbd_odometry`` with the photometric term
  (``RGBDOdometryJacobianFromColorTerm``, Steinbruecker et al. 2011);
- ``hybrid``: the same with the photometric and depth terms (``RGBDOdometryJacobianFromHybridTerm``,
  Kerl et al. 2013), Open3D's default;
- ``icp_point_to_plane``: ``open3d.pipelines.registration.registration_icp`` with
  ``TransformationEstimationPointToPlane`` on voxel-downsampled back-projected depth (normals
  of the target from a hybrid radius / k-nearest search).

Each estimate is the motion of the newer frame's camera into the older one's (Open3D's source
is the newer frame, its target the older), so ``pose_new = pose_old @ T``. A pair the estimator
reports as failed keeps the previous pose (zero motion) and is counted.

Open3D is an optional dependency (the ``odometry`` extra, ``open3d-cpu``); it links against
``libusb-1.0.so.0`` at import, which a fresh machine may lack: then the copy the
``libusb-package`` wheel ships is loaded first (:func:`load_open3d`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from gsg_core.libusb import LibusbMissing, import_with_libusb
from gsg_core.types import Frame

METHODS = ("color", "hybrid", "icp_point_to_plane")

INSTALL_HINT = "pip install 'gsg[odometry]'"


@dataclass(frozen=True)
class BaselineOptions:
    """Parameters of the three estimators (metres)."""

    depth_max: float = 4.0
    """Depth beyond this is ignored by the RGB-D odometry (Open3D's default)."""
    depth_diff_max: float = 0.03
    """Largest depth difference of an RGB-D odometry correspondence (Open3D's default)."""
    iterations: tuple[int, ...] = (20, 10, 5)
    """Gauss-Newton iterations per image-pyramid level, finest first (Open3D's default)."""
    voxel: float = 0.02
    """Voxel size the ICP point clouds are downsampled to."""
    icp_max_distance: float = 0.05
    """Largest ICP correspondence distance."""
    normal_radius: float = 0.08
    normal_max_nn: int = 30
    icp_iterations: int = 30


@dataclass
class BaselineTrajectory:
    """One estimator's chained trajectory over the frames."""

    method: str
    poses: np.ndarray
    """[N,4,4] float64 camera-to-world, the first the first frame's true pose."""
    seconds: list[float] = field(default_factory=list)
    """Wall time of each frame pair (converting the newer frame and estimating the motion)."""
    failed: list[int] = field(default_factory=list)
    """Frame indices whose motion the estimator reported as failed (zero motion used)."""


def load_open3d() -> tuple[ModuleType | None, str]:
    """(open3d, "") or (None, why it cannot be used). Without a system libusb-1.0 the copy of
    the ``libusb-package`` wheel is loaded with global symbols before importing again
    (:func:`gsg_core.libusb.import_with_libusb`)."""
    try:
        return import_with_libusb("open3d"), ""
    except LibusbMissing as exc:
        return None, (f"open3d needs libusb-1.0 ({exc.first}) and the libusb-package fallback "
                      f"failed ({exc.fallback}); apt-get install libusb-1.0-0 or {INSTALL_HINT}")  # fmt: skip
    except ImportError as exc:
        return None, f"open3d is not installed or failed to import ({exc}); {INSTALL_HINT}"
    except OSError as exc:  # a broken shared library
        return None, f"open3d failed to load: {exc}"


def _intrinsic(o3d: ModuleType, frame: Frame) -> Any:
    c = frame.camera
    return o3d.camera.PinholeCameraIntrinsic(c.width, c.height, c.fx, c.fy, c.cx, c.cy)


def _rgbd(o3d: ModuleType, frame: Frame, opts: BaselineOptions) -> Any:
    color = o3d.geometry.Image(np.ascontiguousarray(frame.rgb))
    depth = o3d.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32))
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        color, depth, depth_scale=1.0, depth_trunc=opts.depth_max, convert_rgb_to_intensity=True
    )


def _cloud(o3d: ModuleType, frame: Frame, opts: BaselineOptions) -> Any:
    depth = o3d.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32))
    pcd = o3d.geometry.PointCloud.create_from_depth_image(
        depth, _intrinsic(o3d, frame), np.eye(4), depth_scale=1.0, depth_trunc=opts.depth_max
    )
    pcd = pcd.voxel_down_sample(opts.voxel)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
        radius=opts.normal_radius, max_nn=opts.normal_max_nn))  # fmt: skip
    return pcd


def _estimator(o3d: ModuleType, method: str, opts: BaselineOptions) -> Any:
    """prepare(frame) -> data, motion(new_data, old_data, frame) -> (ok, [4,4] new-to-old)."""
    od, reg = o3d.pipelines.odometry, o3d.pipelines.registration
    if method in ("color", "hybrid"):
        jac = (od.RGBDOdometryJacobianFromColorTerm() if method == "color"
               else od.RGBDOdometryJacobianFromHybridTerm())  # fmt: skip
        option = od.OdometryOption(o3d.utility.IntVector(list(opts.iterations)),
                                   opts.depth_diff_max, 0.0, opts.depth_max)  # fmt: skip

        def motion(new: Any, old: Any, frame: Frame) -> tuple[bool, np.ndarray]:
            ok, T, _info = od.compute_rgbd_odometry(new, old, _intrinsic(o3d, frame), np.eye(4),
                                                    jac, option)  # fmt: skip
            return bool(ok), np.asarray(T, np.float64)

        return (lambda f: _rgbd(o3d, f, opts)), motion
    if method == "icp_point_to_plane":
        est = reg.TransformationEstimationPointToPlane()
        crit = reg.ICPConvergenceCriteria(max_iteration=opts.icp_iterations)

        def motion(new: Any, old: Any, frame: Frame) -> tuple[bool, np.ndarray]:
            if len(new.points) < 3 or len(old.points) < 3:
                return False, np.eye(4)
            res = reg.registration_icp(new, old, opts.icp_max_distance, np.eye(4), est, crit)
            ok = res.fitness > 0 and np.isfinite(res.transformation).all()
            return bool(ok), np.asarray(res.transformation, np.float64)

        return (lambda f: _cloud(o3d, f, opts)), motion
    raise ValueError(f"unknown odometry method {method!r} (one of {', '.join(METHODS)})")


def chain_odometry(o3d: ModuleType, frames: Sequence[Frame], method: str,
                   opts: BaselineOptions | None = None) -> BaselineTrajectory:  # fmt: skip
    """The trajectory of ``method`` over ``frames`` (consecutive, each with a true pose for the
    start), chained from ``frames[0].gt_pose`` (module docstring)."""
    opts = opts or BaselineOptions()
    prepare, motion = _estimator(o3d, method, opts)
    start = frames[0].gt_pose if frames[0].gt_pose is not None else np.eye(4)
    poses = [np.asarray(start, np.float64)]
    out = BaselineTrajectory(method, np.zeros((0, 4, 4)))
    old = prepare(frames[0])
    for f in frames[1:]:
        t0 = time.perf_counter()
        new = prepare(f)
        ok, T = motion(new, old, f)
        out.seconds.append(time.perf_counter() - t0)
        if not ok:
            out.failed.append(f.index)
            T = np.eye(4)
        poses.append(poses[-1] @ T)
        old = new
    out.poses = np.stack(poses)
    return out
