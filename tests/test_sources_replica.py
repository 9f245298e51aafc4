"""The replica source on small generated NICE-SLAM-layout folders, checked numerically."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from gsg_core.errors import SourceError
from gsg_core.ground_truth import (
    SceneChange,
    SceneGroundTruth,
    SceneObject,
    SemanticPoints,
    support_from_parents,
)
from gsg_core.io.replica import DEPTH_SCALE, JPEG_QUALITY, read_traj, write_replica_sequence
from gsg_core.types import Camera, Frame, PoseSource
from gsg_plugins.sources.replica import ReplicaConfig, ReplicaSource

W, H = 32, 24
SCALE = DEPTH_SCALE
BOX_FIELDS = ("center", "bbox_min", "bbox_max")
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


# ---------------------------------------------------------------------------------------------
# cam_params.json


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"fx": "abc"}, r"camera\.fx must be a positive number, got 'abc'"),
        ({"fy": -3.0}, r"camera\.fy must be a positive number, got -3\.0"),
        ({"cx": None}, r"camera\.cx must be a number, got None"),
        ({"w": -32}, r"camera\.w must be a positive integer, got -32"),
        ({"h": 24.5}, r"camera\.h must be a positive integer, got 24\.5"),
        ({"h": True}, r"camera\.h must be a positive integer, got True"),
        ({"scale": 0}, r"camera\.scale must be a positive number, got 0"),
        ({"cy": ...}, r"camera\.cy is missing"),
    ],
)
def test_bad_cam_params_name_the_file_and_key(tmp_path: Path, edit: dict, message: str) -> None:
    root = make_replica(tmp_path / "s", n=2)
    cam = {k: v for k, v in {**CAM, **edit}.items() if v is not ...}  # ... = leave the key out
    (root / "cam_params.json").write_text(json.dumps({"camera": cam}))
    with pytest.raises(SourceError, match=re.escape(f"{root / 'cam_params.json'}: ") + message):
        ReplicaSource(ReplicaConfig(path=root))


def test_cam_params_structure_and_parent_folder(tmp_path: Path) -> None:
    root = make_replica(tmp_path / "s", n=2, cam_params=False)
    (root / "cam_params.json").write_text('{"camera": [1, 2]}')
    with pytest.raises(SourceError, match=r"cam_params\.json: expected \{\"camera\""):
        ReplicaSource(ReplicaConfig(path=root))
    (root / "cam_params.json").write_text('{"camera": {"w": 3')
    with pytest.raises(SourceError, match=r"cam_params\.json: not valid JSON"):
        ReplicaSource(ReplicaConfig(path=root))
    # NICE-SLAM's download keeps one cam_params.json beside the scene folders; no "scale" given
    (root / "cam_params.json").unlink()
    cam = {k: v for k, v in CAM.items() if k != "scale"}
    (tmp_path / "cam_params.json").write_text(json.dumps({"camera": {**cam, "fx": 25.0}}))
    src = ReplicaSource(ReplicaConfig(path=root, cx=15.0))
    assert src.cam_params_file == tmp_path / "cam_params.json"
    assert (src.camera.fx, src.camera.cx, src.camera.cy) == (25.0, 15.0, 12.0)
    assert src.depth_scale == DEPTH_SCALE


def test_bad_cam_params_through_the_cli(tmp_path: Path, capsys) -> None:
    from gsg_core.cli.main import main

    root = make_replica(tmp_path / "s", n=2)
    (root / "cam_params.json").write_text(json.dumps({"camera": {**CAM, "fx": "abc"}}))
    argv = ["sources", "inspect", "--set", "source.type=replica", "--set", f"source.path={root}"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        f"gsg: error: {root / 'cam_params.json'}: camera.fx must be a positive number, got 'abc'"
    )


def test_bad_intrinsics_in_the_config_are_config_errors(tmp_path: Path) -> None:
    from gsg_core.config import from_dict
    from gsg_core.errors import ConfigError

    for key, bad in (("fx", -1.0), ("fy", 0.0), ("cx", float("nan")), ("depth_scale", 0.0)):
        with pytest.raises(ConfigError, match=key):
            from_dict(ReplicaConfig, {"path": str(tmp_path), key: bad}, "source")


# ---------------------------------------------------------------------------------------------
# missing images in the middle of the sequence


def test_missing_colour_in_the_middle_raises_or_skips(tmp_path: Path, caplog) -> None:
    root = make_replica(tmp_path / "s", n=4)
    gone = root / "results" / "frame000002.jpg"
    gone.unlink()
    with pytest.raises(SourceError, match=re.escape(f"frame 2: colour image not found: {gone}")):
        ReplicaSource(ReplicaConfig(path=root))
    with caplog.at_level("WARNING"):
        src = ReplicaSource(ReplicaConfig(path=root, on_error="skip"))
    assert len(src) == 3 and src.n_total == 4
    frames = list(src)
    assert [round(f.timestamp * 30) for f in frames] == [0, 1, 3]
    np.testing.assert_allclose(frames[2].pose, _pose(3), atol=1e-9)
    assert src.skips.count == 1 and str(gone) in src.skips.skipped[0][1]
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1 and "frame 2" in warned[0] and str(gone) in warned[0]


def test_missing_last_colour_depth_and_instances_are_seen(tmp_path: Path, caplog) -> None:
    root = make_replica(tmp_path / "s", n=5)
    color = root / "results" / "frame000004.jpg"  # the last frame: only its depth is left
    depth = root / "results" / "depth000001.png"
    inst = root / "instances" / "inst000002.png"
    for p in (color, depth, inst):
        p.unlink()
    with pytest.raises(SourceError) as err:
        ReplicaSource(ReplicaConfig(path=root))
    for want in (
        f"frame 1: depth image not found: {depth}",
        f"frame 2: instance image not found: {inst}",
        f"frame 4: colour image not found: {color}",
    ):
        assert want in str(err.value)
    with caplog.at_level("WARNING"):
        src = ReplicaSource(ReplicaConfig(path=root, on_error="skip"))
    assert [f.gt_pose[0, 3] for f in src] == pytest.approx([_pose(k)[0, 3] for k in (0, 3)])
    warned = " | ".join(r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    assert all(str(p) in warned for p in (color, depth, inst))
    # without instances the frame with no instance image is complete
    assert len(ReplicaSource(ReplicaConfig(path=root, on_error="skip", instances=False))) == 3


# ---------------------------------------------------------------------------------------------
# round trip: write_replica_sequence -> the replica source


def _frames_to_write(n: int = 3) -> list[Frame]:
    """Frames with true poses (gt_pose), perturbed streamed poses, depth beyond 10 m and holes."""
    rng = np.random.default_rng(5)
    cam = Camera(20.5, 21.25, 15.75, 11.5, W, H)
    out = []
    for k in range(n):
        depth = _depth_m(k).astype(np.float32) + rng.uniform(0, 1e-3, (H, W)).astype(np.float32)
        depth[0, 0] = 0.0
        depth[1, 1] = 12.0  # beyond the 16-bit range: stored as invalid
        ids = np.zeros((H, W), np.int32)
        ids[4:10, 2 + k : 12 + k] = 7
        ids[15:20, 20:30] = 300
        odo = _pose(k)
        odo[:3, 3] += [0.01 * k, -0.02, 0.003]
        out.append(
            Frame(
                index=k,
                timestamp=k / 30.0,
                rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                depth=depth,
                camera=cam,
                pose=odo,
                pose_source=PoseSource.ODOMETRY,
                gt_pose=_pose(k),
                instance_ids=ids,
                instance_labels={7: "cup", 300: "table"},
            )
        )
    return out


def _truth() -> SceneGroundTruth:
    objs = [
        SceneObject(7, "cup", "Ordinary", 300, [0.1, 0.2, 0.85], [0.05, 0.15, 0.8], [0.2, 0.3, 1]),
        SceneObject(300, "table", "Asset", None, [0.0, 0.0, 0.4], [-0.5, -0.4, 0.0], [0.5, 0.4, 1]),
    ]
    rng = np.random.default_rng(1)
    sem = SemanticPoints(rng.random((20, 3)), np.arange(20) % 2 * 7, np.arange(20) % 2,
                         ["background", "cup"])  # fmt: skip
    changes = [SceneChange("relocate", 7, "cup", [0.1, 0.2, 0.85], [1.0 / 3.0, 2.0, 0.85])]
    return SceneGroundTruth(objs, support_from_parents(objs), sem, changes)


def same_objects(a: list[SceneObject], b: list[SceneObject]) -> bool:
    """Same ids, labels, categories, parents and bit-identical boxes, in the same order."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if (x.id, x.label, x.category, x.parent) != (y.id, y.label, y.category, y.parent):
            return False
        if not all(np.array_equal(getattr(x, f), getattr(y, f)) for f in BOX_FIELDS):
            return False
    return True


def _jpeg_decode(rgb: np.ndarray) -> np.ndarray:
    """What a JPEG of ``rgb`` at the layout's quality with 4:4:4 chroma decodes to (RGB)."""
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY,
              cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]  # fmt: skip
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), params)
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1]


def test_write_then_read_round_trip(tmp_path: Path) -> None:
    written, truth = _frames_to_write(), _truth()
    res = write_replica_sequence(tmp_path / "seq", written, truth)
    assert (res.frames, res.objects, res.changes, res.semantic_points) == (3, 2, 1, 20)
    eps = 4 * np.finfo(np.float64).eps  # poses are re-orthonormalised on reading (SVD rounding)
    for poses in ("ground_truth", "odometry"):
        src = ReplicaSource(ReplicaConfig(path=tmp_path / "seq", poses=poses))
        assert src.camera == written[0].camera and src.depth_scale == DEPTH_SCALE
        frames = list(src)
        assert len(frames) == len(written)
        for f, w in zip(frames, written, strict=True):
            assert f.index == w.index and f.timestamp == pytest.approx(w.timestamp)
            np.testing.assert_array_equal(f.rgb, _jpeg_decode(w.rgb))
            # depth: whole units of 1/DEPTH_SCALE m, rounded; 0 where invalid or beyond 65535 units
            units = np.round(w.depth.astype(np.float64) * DEPTH_SCALE)
            units[units > 65535] = 0
            np.testing.assert_array_equal(
                f.depth, units.astype(np.float32) / np.float32(DEPTH_SCALE)
            )
            assert (
                f.depth[1, 1] == 0.0
                and np.abs(f.depth - w.depth)[2:, 2:].max() <= 0.5 / DEPTH_SCALE + 1e-6
            )
            np.testing.assert_array_equal(f.instance_ids, w.instance_ids)
            assert f.instance_labels == w.instance_labels
            assert np.abs(f.gt_pose - w.gt_pose).max() <= eps
            want = w.pose if poses == "odometry" else w.gt_pose
            assert np.abs(f.pose - want).max() <= eps
            assert f.pose_source == (
                PoseSource.ODOMETRY if poses == "odometry" else PoseSource.GROUND_TRUTH
            )
    # traj files hold the poses bit-exact
    np.testing.assert_array_equal(
        read_traj(tmp_path / "seq" / "traj.txt"), [w.gt_pose for w in written]
    )
    np.testing.assert_array_equal(
        read_traj(tmp_path / "seq" / "traj_odometry.txt"), [w.pose for w in written]
    )
    back = src.ground_truth()
    assert same_objects(back.objects, truth.objects) and back.support == truth.support
    np.testing.assert_array_equal(back.semantic.points, truth.semantic.points)
    np.testing.assert_array_equal(back.semantic.object_ids, truth.semantic.object_ids)
    np.testing.assert_array_equal(back.semantic.labels, truth.semantic.labels)
    assert back.semantic.class_names == truth.semantic.class_names
    assert [(c.type, c.object_id, c.label) for c in back.changes] == [("relocate", 7, "cup")]
    np.testing.assert_array_equal(back.changes[0].after_center, truth.changes[0].after_center)
    assert back.changes[0].before_center is not None
    np.testing.assert_array_equal(back.changes[0].before_center, truth.changes[0].before_center)


def test_round_trip_without_ground_truth_or_odometry(tmp_path: Path) -> None:
    written = _frames_to_write(2)
    for w in written:
        w.pose, w.instance_ids, w.instance_labels = w.gt_pose.copy(), None, None
    write_replica_sequence(tmp_path / "seq", written)
    assert not (tmp_path / "seq" / "traj_odometry.txt").exists()
    src = ReplicaSource(ReplicaConfig(path=tmp_path / "seq", poses="odometry"))
    assert src.ground_truth() is None
    f = next(iter(src))
    assert f.instance_ids is None and f.pose_source == PoseSource.ODOMETRY
    assert np.abs(f.pose - written[0].gt_pose).max() <= 4 * np.finfo(np.float64).eps
