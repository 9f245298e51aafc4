"""Maps stand alone: a map made from a stream without poses (a TUM-layout sequence without
groundtruth.txt, written from the synthetic scene) stores its tracked trajectory and camera;
`gsg render` and `gsg eval recon` use them, and `gsg render --frame K` still works after the
source folder is gone (eval recon then names the missing source)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from gsg_core.cli.main import main
from gsg_core.io.map_render import map_config, render_picture
from gsg_core.io.store import load_map, tum_text
from gsg_core.pipeline import build_one
from gsg_core.types import Camera

T0 = 1305031102.0
"""First timestamp of the sequence (a TUM-like clock), seconds."""
N_FRAMES = 5
MAPPING = ["detector.type=none", "mapping.iterations=2", "mapping.iterations_first=4",
           "mapping.visible_pixels=20", "mapping.holdout_every=3"]  # fmt: skip
"""Tiny mapping; frame 2 is held out."""


def make_tum_sequence(root: Path, with_gt: bool) -> tuple[np.ndarray, np.ndarray, Camera]:
    """The first N_FRAMES frames of the small synthetic scene (a 400-frame loop, so that the
    camera moves a few centimetres per frame) as a TUM RGB-D folder at 30 Hz; groundtruth.txt
    only ``with_gt``. Returns the timestamps, the true poses and the camera."""
    from gsg_plugins.sources.synthetic.source import SyntheticConfig, SyntheticSource

    src = SyntheticSource(SyntheticConfig(preset="small", frames=400, width=64, height=48,
                                          workers=1))  # fmt: skip
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    lines: dict[str, list[str]] = {"rgb": [], "depth": []}
    stamps, poses = [], []
    for i in range(N_FRAMES):
        f = src.frame(i)
        t = T0 + i / 30.0
        name = f"{t:.6f}.png"
        cv2.imwrite(str(root / "rgb" / name), f.rgb[..., ::-1])
        cv2.imwrite(str(root / "depth" / name), np.round(f.depth * 5000).astype(np.uint16))
        for kind in lines:
            lines[kind].append(f"{t:.6f} {kind}/{name}")
        stamps.append(float(f"{t:.6f}"))
        poses.append(f.gt_pose)
    for kind, rows in lines.items():
        (root / f"{kind}.txt").write_text("\n".join(rows) + "\n")
    stamps, poses = np.array(stamps), np.stack(poses)
    if with_gt:
        (root / "groundtruth.txt").write_text(tum_text(stamps, poses))
    return stamps, poses, f.camera


def _sets(seq: Path, camera: Camera, *extra: str) -> list[str]:
    intr = f"source.intrinsics=[{camera.fx},{camera.fy},{camera.cx},{camera.cy}]"
    out = []
    for s in ("source.type=tum", f"source.path={seq}", intr, *MAPPING, *extra):
        out += ["--set", s]
    return out


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["-q", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def unposed(tmp_path_factory) -> dict:
    """A map of a sequence that has no poses at all (every pose tracked)."""
    root = tmp_path_factory.mktemp("unposed")
    stamps, true, camera = make_tum_sequence(root / "seq", with_gt=False)
    out = root / "map"
    assert main(["-q", "run", *_sets(root / "seq", camera), "--out", str(out)]) == 0
    return {"root": root, "seq": root / "seq", "map": out, "stamps": stamps, "true": true,
            "camera": camera}  # fmt: skip


@pytest.mark.slow
def test_the_map_stores_the_tracked_trajectory_and_the_camera(unposed: dict, capsys) -> None:
    m = load_map(unposed["map"])
    t = m.trajectory
    assert t is not None and len(t) == 4 and t.frames.tolist() == [0, 1, 3, 4]  # 2 held out
    assert np.abs(t.timestamps - unposed["stamps"][[0, 1, 3, 4]]).max() < 1e-6
    assert t.visits.tolist() == [0] * 4 and not t.has_true.any()
    assert t.cameras == [unposed["camera"]]
    assert not (unposed["map"] / "trajectory_gt.txt").exists()
    assert np.abs(t.poses[0] - np.eye(4)).max() < 1e-9  # the first frame defines the map frame
    assert np.abs(t.poses[-1][:3, 3]).max() > 0.01  # and tracking moved the others
    # the tracked trajectory against the scene's true one, given as a TUM file
    gt = unposed["root"] / "true.txt"
    gt.write_text(tum_text(unposed["stamps"], unposed["true"]))
    rc, out, err = _cli(capsys, "eval", "traj", str(unposed["map"]), "--gt", str(gt), "--json")
    assert rc == 0, err
    res = json.loads(out)
    assert res["poses"] == {"estimated": 4, "true": 5, "matched": 4}
    assert res["ate_m"]["aligned"]["rmse"] < 0.03 < res["ate_m"]["unaligned"]["rmse"]
    assert res["rpe"]["rotation_deg"]["max"] < 3.0
    rc, _, err = _cli(capsys, "eval", "traj", str(unposed["map"]))
    assert rc == 2 and "no true poses" in err and "--gt FILE" in err


def _reference_picture(map_dir: Path, pose: np.ndarray, camera: Camera) -> np.ndarray:
    saved = load_map(map_dir)
    renderer = build_one(map_config(map_dir, None, []), "renderer")
    return render_picture(renderer, saved.gaussians, camera, pose)


@pytest.mark.slow
def test_render_and_eval_recon_use_the_tracked_poses(unposed: dict, capsys) -> None:
    png = unposed["root"] / "f3.png"
    rc, out, err = _cli(capsys, "render", str(unposed["map"]), "--frame", "3", "--out", str(png))
    assert rc == 0, err
    assert "64x48, mapped pose" in out
    t = load_map(unposed["map"]).trajectory
    want = _reference_picture(unposed["map"], t.poses[2], unposed["camera"])
    assert np.array_equal(cv2.imread(str(png))[..., ::-1], want)
    rc, out, err = _cli(capsys, "eval", "recon", str(unposed["map"]), "--json")
    assert rc == 0, err
    res = json.loads(out)
    train, held = res["train"], res["held_out"]
    assert train["n_views"] == 4 and train["frames"] == [0, 1, 3, 4]
    assert train["poses"] == {"mapped": 4} and train["psnr"] > 20
    assert held["n_views"] == 0 and held["no_pose"] == [2]  # held out, never tracked


@pytest.mark.slow
def test_a_map_whose_source_is_gone_still_renders(unposed: dict, capsys) -> None:
    seq, gone = unposed["seq"], unposed["root"] / "moved-away"
    before = unposed["root"] / "before.png"
    assert main(["-q", "render", str(unposed["map"]), "--frame", "1", "--out", str(before)]) == 0
    shutil.move(seq, gone)
    try:
        after = unposed["root"] / "after.png"
        rc, _, err = _cli(capsys, "render", str(unposed["map"]), "--frame", "1", "--out",
                          str(after))  # fmt: skip
        assert rc == 0, err
        assert after.read_bytes() == before.read_bytes()
        pose = unposed["root"] / "pose.txt"
        np.savetxt(pose, load_map(unposed["map"]).trajectory.poses[1])
        rc, out, err = _cli(capsys, "render", str(unposed["map"]), "--pose", str(pose), "--out",
                            str(unposed["root"] / "p.png"))  # fmt: skip
        assert rc == 0 and "64x48, file pose" in out, err
        assert (unposed["root"] / "p.png").read_bytes() == before.read_bytes()
        rc, out, err = _cli(capsys, "eval", "recon", str(unposed["map"]), "--json")
        assert rc == 1 and out == ""
        assert "gsg eval recon" in err and f"source.path={seq}" in err and "rgb.txt" in err
        assert "Traceback" not in err
        rc, _, err = _cli(capsys, "render", str(unposed["map"]), "--frame", "2", "--out",
                          str(unposed["root"] / "held.png"))  # fmt: skip
        assert rc == 1 and "did not map" in err and f"source.path={seq}" in err
    finally:
        shutil.move(gone, seq)


@pytest.mark.slow
def test_poses_none_with_true_poses_and_a_resume(tmp_path: Path, capsys) -> None:
    """source.poses=none on a sequence with groundtruth.txt: every pose is tracked, the true ones
    are stored beside them; a resumed run appends its frames to the same visit."""
    stamps, true, camera = make_tum_sequence(tmp_path / "seq", with_gt=True)
    out = tmp_path / "map"
    first = _sets(tmp_path / "seq", camera, "source.poses=none", "mapping.max_frames=2")
    assert _cli(capsys, "run", *first, "--out", str(out))[0] == 0
    assert len(load_map(out).trajectory) == 2
    assert _cli(capsys, "run", "--resume", str(out), "--set", "mapping.max_frames=0")[0] == 0
    t = load_map(out).trajectory
    assert t.frames.tolist() == [0, 1, 3, 4] and t.visits.tolist() == [0] * 4
    assert t.has_true.all() and np.abs(t.true_poses - true[[0, 1, 3, 4]]).max() < 1e-6
    assert np.abs(t.poses[0] - np.eye(4)).max() < 1e-9  # tracked, not the true pose
    rc, res, err = _cli(capsys, "eval", "traj", str(out), "--json")
    assert rc == 0, err
    res = json.loads(res)
    assert res["gt"] == str(out / "trajectory_gt.txt") and res["poses"]["matched"] == 4
    assert res["ate_m"]["aligned"]["rmse"] < 0.03 < res["ate_m"]["unaligned"]["rmse"]
    png = tmp_path / "f1.png"
    rc, text, err = _cli(capsys, "render", str(out), "--frame", "1", "--out", str(png))
    assert rc == 0 and "true pose" in text, err
    assert np.array_equal(cv2.imread(str(png))[..., ::-1],
                          _reference_picture(out, t.true_poses[1], camera))  # fmt: skip
