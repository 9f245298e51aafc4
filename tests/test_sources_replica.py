"""The replica source on small generated NICE-SLAM-layout folders, checked numerically."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from gsg_core.errors import SourceError
from gsg_core.types import PoseSource
from gsg_plugins.sources.replica import ReplicaConfig, ReplicaSource

W, H = 32, 24
SCALE = 6553.5
CAM = {"w": W, "h": H, "fx": 20.0, "fy": 21.0, "cx": 16.0, "cy": 12.0, "scale": SCALE}


def _pose(k: int) -> np.ndarray:
    a = 0.1 * k
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.5 * k, -0.25 * k, 1.5]
    return T


def _depth_m(k: int) -> np.ndarray:
    """A ramp 0.5 .. ~4 m, different per frame; a hole at (0, 0)."""
    yy, xx = np.mgrid[0:H, 0:W]
    d = 0.5 + 0.1 * xx + 0.05 * yy + 0.2 * k
    d[0, 0] = 0.0
    return d


def _rgb(k: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = 200  # red channel (RGB order)
    img[..., 1] = 40 * k
    img[:, W // 2 :, 2] = 120
    return img


def make_replica(root: Path, n: int = 4, cam_params: bool = True, instances: bool = True) -> Path:
    (root / "results").mkdir(parents=True)
    lines = []
    for k in range(n):
        cv2.imwrite(
            str(root / "results" / f"frame{k:06d}.jpg"),
            cv2.cvtColor(_rgb(k), cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, 100],
        )
        cv2.imwrite(
            str(root / "results" / f"depth{k:06d}.png"),
            np.round(_depth_m(k) * SCALE).astype(np.uint16),
        )
        lines.append(" ".join(f"{v:.10f}" for v in _pose(k).reshape(-1)))
    (root / "traj.txt").write_text("\n".join(lines) + "\n")
    if cam_params:
        (root / "cam_params.json").write_text(json.dumps({"camera": CAM}))
    if instances:
        (root / "instances").mkdir()
        for k in range(n):
            ids = np.zeros((H, W), np.uint16)
            ids[4:10, 2 + k : 12 + k] = 7
            ids[15:20, 20:30] = 300
            cv2.imwrite(str(root / "instances" / f"inst{k:06d}.png"), ids)
        objs = {
            "7": {
                "label": "cup",
                "category": "Ordinary",
                "parent": 300,
                "center": [0, 0, 0],
                "bbox_min": [0, 0, 0],
                "bbox_max": [1, 1, 1],
            },
            "300": {
                "label": "table",
                "category": "Asset",
                "parent": None,
                "center": [0, 0, 0],
                "bbox_min": [0, 0, 0],
                "bbox_max": [1, 1, 1],
            },
        }
        (root / "instances" / "objects.json").write_text(json.dumps(objs))
    return root


def test_reads_frames_poses_depth_and_instances(tmp_path: Path) -> None:
    src = ReplicaSource(ReplicaConfig(path=make_replica(tmp_path / "s")))
    assert len(src) == 4
    cam = src.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (20.0, 21.0, 16.0, 12.0, W, H)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2, 3]
    for k, f in enumerate(frames):
        np.testing.assert_allclose(f.depth, _depth_m(k), atol=0.5 / SCALE)
        assert f.depth[0, 0] == 0.0
        # JPEG blurs chroma at the colour edge: compare means, and the channel order exactly
        assert np.abs(f.rgb.astype(int) - _rgb(k)).mean() < 3
        assert tuple(f.rgb[5, 3].astype(int)) == pytest.approx((200, 40 * k, 0), abs=3)
        np.testing.assert_allclose(f.pose, _pose(k), atol=1e-9)
        np.testing.assert_allclose(f.gt_pose, _pose(k), atol=1e-9)
        assert f.pose_source == PoseSource.GROUND_TRUTH
        assert f.instance_ids.dtype == np.int32
        assert f.instance_ids[5, 3 + k] == 7 and f.instance_ids[16, 25] == 300
        assert f.instance_ids[0, 0] == 0
        assert f.instance_labels == {7: "cup", 300: "table"}
        assert f.timestamp == pytest.approx(k / 30.0)


def test_stride_start_end_resize_and_truncation(tmp_path: Path) -> None:
    root = make_replica(tmp_path / "s", n=6)
    cfg = ReplicaConfig(path=root, start=1, end=6, stride=2, resize=(16, 12), depth_trunc=2.0)
    src = ReplicaSource(cfg)
    assert len(src) == 3
    cam = src.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (10.0, 10.5, 8.0, 6.0, 16, 12)
    frames = list(src)
    for f, k in zip(frames, [1, 3, 5], strict=True):
        np.testing.assert_allclose(f.pose, _pose(k), atol=1e-9)
        assert f.depth.shape == (12, 16) and f.rgb.shape == (12, 16, 3)
        # nearest-neighbour: every output depth is one of the input depths (or truncated to 0)
        full = _depth_m(k)
        ref = np.where(full > 2.0, 0.0, full)
        vals = np.unique(np.round(ref * SCALE))
        assert np.all(np.isin(np.round(f.depth * SCALE), vals))
        assert f.depth.max() <= 2.0
        assert f.instance_ids.shape == (12, 16)
    # downscale is the same as resize to half size
    half = ReplicaSource(ReplicaConfig(path=root, downscale=2.0))
    assert half.camera == cam


def test_odometry_and_none_pose_modes(tmp_path: Path) -> None:
    root = make_replica(tmp_path / "s", n=2)
    f = next(iter(ReplicaSource(ReplicaConfig(path=root, poses="odometry"))))
    assert f.pose_source == PoseSource.ODOMETRY
    np.testing.assert_allclose(f.pose, _pose(0))
    f = next(iter(ReplicaSource(ReplicaConfig(path=root, poses="none"))))
    assert f.pose is None and f.pose_source == PoseSource.NONE
    np.testing.assert_allclose(f.gt_pose, _pose(0))


def test_intrinsics_from_config_and_missing(tmp_path: Path) -> None:
    root = make_replica(tmp_path / "s", n=2, cam_params=False, instances=False)
    with pytest.raises(SourceError, match="fx"):
        ReplicaSource(ReplicaConfig(path=root))
    src = ReplicaSource(
        ReplicaConfig(path=root, fx=30.0, fy=30.0, cx=15.5, cy=11.5, depth_scale=1000.0)
    )
    assert src.camera.width == W and src.camera.fx == 30.0
    f = next(iter(src))
    assert f.instance_ids is None
    np.testing.assert_allclose(f.depth, np.round(_depth_m(0) * SCALE) / 1000.0, rtol=1e-6)


def test_missing_depth_raises_or_skips(tmp_path: Path) -> None:
    root = make_replica(tmp_path / "s", n=3)
    (root / "results" / "depth000001.png").unlink()
    with pytest.raises(SourceError, match=r"frame 1.*depth000001\.png"):
        list(ReplicaSource(ReplicaConfig(path=root)))
    src = ReplicaSource(ReplicaConfig(path=root, on_error="skip"))
    frames = list(src)
    assert len(frames) == 2 and src.skips.count == 1
    np.testing.assert_allclose(frames[1].pose, _pose(2))
    assert "depth000001.png" in src.skips.skipped[0][1]


def test_corrupt_image_and_size_mismatch(tmp_path: Path) -> None:
    root = make_replica(tmp_path / "s", n=3)
    (root / "results" / "frame000001.jpg").write_bytes(b"not a jpeg at all")
    cv2.imwrite(str(root / "results" / "depth000002.png"), np.zeros((H // 2, W // 2), np.uint16))
    src = ReplicaSource(ReplicaConfig(path=root))
    it = iter(src)
    next(it)
    with pytest.raises(SourceError, match=r"frame 1.*frame000001\.jpg"):
        next(it)
    with pytest.raises(SourceError, match=r"frame 2.*mismatch"):
        list(ReplicaSource(ReplicaConfig(path=root, start=2)))


def test_nonrigid_pose_and_empty(tmp_path: Path) -> None:
    root = make_replica(tmp_path / "s", n=3)
    lines = (root / "traj.txt").read_text().splitlines()
    bad = _pose(1)
    bad[:3, :3] *= 2.0  # a scaled rotation is not rigid
    lines[1] = " ".join(str(v) for v in bad.reshape(-1))
    (root / "traj.txt").write_text("\n".join(lines))
    with pytest.raises(SourceError, match=r"traj\.txt line 2 \(frame 1\).*orthonormal"):
        ReplicaSource(ReplicaConfig(path=root))
    src = ReplicaSource(ReplicaConfig(path=root, on_error="skip"))
    assert len(src) == 2 and src.skips.count == 1
    empty = tmp_path / "empty"
    (empty / "results").mkdir(parents=True)
    (empty / "traj.txt").write_text("")
    with pytest.raises(SourceError, match="empty sequence"):
        ReplicaSource(ReplicaConfig(path=empty))
    with pytest.raises(SourceError, match="no frames selected"):
        ReplicaSource(ReplicaConfig(path=root, start=10))


def test_registered_and_configurable(tmp_path: Path) -> None:
    from gsg_core.config import from_dict
    from gsg_core.registry import default_registry

    root = make_replica(tmp_path / "s", n=2)
    spec = default_registry().get("source", "replica")
    cfg = from_dict(spec.config_cls, {"path": str(root), "stride": 2, "resize": [16, 12]}, "source")
    src = default_registry().create("source", "replica", cfg)
    assert len(src) == 1 and src.camera.width == 16


def test_bad_common_options_are_config_errors(tmp_path: Path) -> None:
    from gsg_core.config import from_dict
    from gsg_core.errors import ConfigError

    for bad in ({"stride": 0}, {"start": 5, "end": 5}, {"resize": [0, 10]}, {"depth_trunc": -1.0}):
        with pytest.raises(ConfigError):
            from_dict(ReplicaConfig, {"path": str(tmp_path), **bad}, "source")
