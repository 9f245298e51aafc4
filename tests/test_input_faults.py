"""Bad input through the CLI: every case is refused with an error that names the file, key or
frame (exit 2 for config/usage, 1 for a bad map or source), never a silent wrong result or an
"unexpected error"."""

from __future__ import annotations

import io
import json
import re
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))

from test_sources_datasets import _pose, make_scannet, make_sevenscenes, make_tum  # noqa: E402
from test_store import make_map  # noqa: E402

from gsg_core.cli.main import main  # noqa: E402
from gsg_core.config import config_to_dict, load_run_config  # noqa: E402
from gsg_core.errors import ConfigError, MapFormatError  # noqa: E402
from gsg_core.io import store  # noqa: E402
from gsg_core.mapping.keyframes import read_keyframes  # noqa: E402

TINY = ["source.frames=2", "source.width=64", "source.height=48", "mapping.final_iterations=2"]
"""--set overrides of a tiny synthetic run (2 frames of 64x48)."""


def _sets(*kv: str) -> list[str]:
    return [a for item in kv for a in ("--set", item)]


def _cli(capsys, argv: list[str]) -> tuple[int, str, str]:
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def tiny_config() -> dict:
    """The resolved config of the tiny synthetic run, as plain data (what a manifest holds)."""
    return config_to_dict(load_run_config(None, TINY))


@pytest.fixture()
def tiny_map(tmp_path: Path, tiny_config: dict) -> Path:
    """A valid map (random Gaussians, two objects) whose manifest names the tiny synthetic run."""
    gs, table = make_map(60)
    path = store.save_map(tmp_path / "map", gs, table, frames_seen=2, config=tiny_config)
    assert len(store.load_map(path).gaussians) == 60  # the unbroken map loads
    return path


def _edit_json(p: Path, fn) -> None:
    data = json.loads(p.read_text())
    fn(data)
    p.write_text(json.dumps(data))


def _render(capsys, map_dir: Path, out: Path, *extra: str) -> tuple[int, str, str]:
    return _cli(capsys, ["render", str(map_dir), "--frame", "0", "--out", str(out), *extra])


# ----------------------------------------------------------------------------------- map files


@pytest.mark.parametrize("count", ["-5", "abc"])
def test_ply_vertex_count_must_be_a_non_negative_integer(tiny_map, tmp_path, capsys, count):
    ply = tiny_map / "gaussians.ply"
    data = ply.read_bytes()
    ply.write_bytes(
        re.sub(rb"element vertex \d+", f"element vertex {count}".encode(), data, count=1)
    )
    rc, _, err = _render(capsys, tiny_map, tmp_path / "x.png")
    assert rc == 1 and "unexpected" not in err
    assert "gaussians.ply" in err and f"'element vertex {count}'" in err
    assert "non-negative integer" in err
    assert not (tmp_path / "x.png").exists()


def test_objects_json_n_obs_must_be_an_integer(tiny_map, tmp_path, capsys):
    _edit_json(tiny_map / "objects.json", lambda recs: recs[0].update(n_obs="many"))
    rc, _, err = _render(capsys, tiny_map, tmp_path / "x.png")
    assert rc == 1 and "unexpected" not in err
    assert "objects.json" in err and "object #0" in err and "'n_obs'" in err and "'many'" in err


def test_manifest_version_must_be_the_integer_1(tiny_map, tmp_path, capsys):
    _edit_json(tiny_map / "manifest.json", lambda m: m.update(version="1"))
    rc, _, err = _render(capsys, tiny_map, tmp_path / "x.png")
    assert rc == 1
    assert "manifest.json" in err and "'version' must be the integer 1" in err and "'1'" in err


@pytest.mark.parametrize("command", [["render", "{map}", "--frame", "0", "--out", "{out}"],
                                     ["eval", "recon", "{map}", "--json"]])  # fmt: skip
def test_manifest_without_config_is_refused(tiny_map, tmp_path, capsys, command):
    _edit_json(tiny_map / "manifest.json", lambda m: m.pop("config"))
    argv = [a.format(map=tiny_map, out=tmp_path / "x.png") for a in command]
    rc, out, err = _cli(capsys, argv)
    assert rc == 1 and out == ""  # no score against some other scene
    assert f"{tiny_map / 'manifest.json'}" in err and "'config'" in err and "-c FILE" in err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.slow
def test_manifest_without_config_renders_with_c(tiny_map, tmp_path, capsys, tiny_config):
    _edit_json(tiny_map / "manifest.json", lambda m: m.pop("config"))
    cfg = tmp_path / "run.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config))
    rc, out, err = _render(capsys, tiny_map, tmp_path / "x.png", "-c", str(cfg))
    assert rc == 0, err
    assert "64x48" in out  # the camera of the config given, not the default 320x240 scene
    assert cv2.imread(str(tmp_path / "x.png")).shape == (48, 64, 3)


def _npz_with_object_array() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, index=np.array([{"a": 1}], dtype=object))
    return buf.getvalue()


@pytest.mark.parametrize("body", [np.random.default_rng(0).bytes(2000), _npz_with_object_array(),
                                  b"PK\x03\x04 not really a zip"])  # fmt: skip
def test_bad_keyframes_file_is_named_and_never_loaded_unsafely(tmp_path, body):
    p = tmp_path / "keyframes.npz"
    p.write_bytes(body)
    with pytest.raises(MapFormatError) as info:
        read_keyframes(p)
    msg = str(info.value)
    assert str(p) in msg and "not a valid keyframes file" in msg
    assert "allow_pickle" not in msg and "pickle.load" not in msg


def test_resume_from_a_map_with_random_keyframes(tiny_map, tmp_path, capsys):
    (tiny_map / "keyframes.npz").write_bytes(np.random.default_rng(1).bytes(4000))
    more = _sets(*TINY, "source.frames=3")  # one frame left to map after the map's two
    argv = ["run", "--resume", str(tiny_map), "--out", str(tmp_path / "out"), *more]
    rc, _, err = _cli(capsys, argv)
    assert rc == 1
    assert "keyframes.npz" in err and "not a valid keyframes file" in err
    assert "pickle" not in err


# ------------------------------------------------------------------------------- CLI arguments


@pytest.mark.parametrize("graph", [False, True])
def test_render_out_directory_is_a_usage_error(tiny_map, tmp_path, capsys, graph):
    argv = (
        ["render", "graph", str(tiny_map)] if graph else ["render", str(tiny_map), "--frame", "0"]
    )
    rc, _, err = _cli(capsys, [*argv, "--out", str(tmp_path)])
    assert rc == 2
    assert f"--out {tmp_path} is a directory" in err and "x.png" in err


def test_config_path_that_is_a_directory(tmp_path, capsys):
    rc, _, err = _cli(capsys, ["sources", "inspect", "-c", str(tmp_path)])
    assert rc == 2
    assert f"config {tmp_path} is a directory" in err and "not found" not in err


# ------------------------------------------------------------------------------- config ranges


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [("mapping.lr_means", "-1", "mapping.lr_means must be > 0, got -1.0"),
     ("mapping.lr_colors", ".nan", "mapping.lr_colors must be > 0, got nan"),
     ("mapping.visible_pixels", "-3", "mapping.visible_pixels must be >= 0, got -3"),
     ("mapping.prune_max_radius", "0", "mapping.prune_max_radius must be > 0"),
     ("mapping.sim_threshold", "1.5", "mapping.sim_threshold must be in [0, 1]"),
     ("mapping.w_depth", "-1", "mapping.w_depth must be >= 0"),
     ("tracking.lr_translation", "-0.1", "tracking.lr_translation must be > 0"),
     ("tracking.lr_decay", "0", "tracking.lr_decay must be in (0, 1]"),
     ("tracking.silhouette_threshold", "2", "tracking.silhouette_threshold must be in [0, 1]"),
     ("tracking.min_pixels", "-1", "tracking.min_pixels must be >= 0"),
     ("update.visible_fraction", "1.5", "update.visible_fraction must be in [0, 1]"),
     ("update.evidence_frames", "0", "update.evidence_frames must be >= 1"),
     ("update.depth_tolerance", "-0.01", "update.depth_tolerance must be >= 0"),
     ("update.moved_max_brightness_ratio", "0.5", "update.moved_max_brightness_ratio must be 0"),
     ("graph.support_radius", "0", "graph.support_radius must be > 0"),
     ("graph.on_height_band", "-0.1", "graph.on_height_band must be >= 0"),
     ("graph.retrieval.anchor_margin", "-1", "graph.retrieval.anchor_margin must be >= 0"),
     ("source.fps", "0", "source.fps: must be > 0, got 0")],
)  # fmt: skip
def test_out_of_range_options_name_the_key(tmp_path, capsys, key, value, message):
    out = tmp_path / "map"
    rc, _, err = _cli(capsys, ["run", "--out", str(out), *_sets(*TINY, f"{key}={value}")])
    assert rc == 2 and message in err and "unexpected" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "kv",
    ["mapping.w_feature=0", "mapping.lr_features=1e-9", "mapping.color_error_threshold=0",
     "tracking.outlier_factor=0", "tracking.outlier_factor=-1", "tracking.lr_decay=1",
     "update.change_threshold=-1", "update.moved_max_brightness_ratio=1.7",
     "update.vacated_fraction=0", "graph.retrieval.min_anchor_score=-1"],
)  # fmt: skip
def test_documented_boundary_values_are_accepted(kv):
    """The 'off' values the docstrings name (0, -1, <= 0) stay valid."""
    cfg = load_run_config(None, [*TINY, kv])
    section, *path, name = kv.split("=")[0].split(".")
    obj = getattr(cfg, section)
    for p in path:
        obj = getattr(obj, p)
    assert getattr(obj, name) == float(kv.split("=")[1])


def test_fps_of_the_dataset_sources_is_checked(tmp_path, capsys):
    root = make_scannet(tmp_path / "scene", n=3)
    for kind in ("scannet", "sevenscenes", "replica"):
        argv = ["sources", "inspect", *_sets(f"source.type={kind}", f"source.path={root}",
                                             "source.fps=-30")]  # fmt: skip
        rc, _, err = _cli(capsys, argv)
        assert rc == 2 and "source.fps must be > 0, got -30" in err, kind
    with pytest.raises(ConfigError, match="source.fps must be > 0"):
        from gsg_plugins.sources.realsense import RealSenseConfig

        RealSenseConfig(fps=0)


# ------------------------------------------------------------------------ missing dataset files


def _scannet(root: Path) -> tuple[Path, Path]:
    make_scannet(root, n=5)
    gone = root / "color" / "2.png"
    return root, gone


def _sevenscenes(root: Path) -> tuple[Path, Path]:
    make_sevenscenes(root, n=5)
    gone = root / "frame-000002.color.png"
    return root, gone


def _tum(root: Path) -> tuple[Path, Path]:
    make_tum(root, n=5)
    gone = sorted((root / "rgb").iterdir())[2]
    return root, gone


@pytest.mark.parametrize(("kind", "make"), [("scannet", _scannet), ("sevenscenes", _sevenscenes),
                                            ("tum", _tum)])  # fmt: skip
def test_missing_colour_frame_in_the_middle(tmp_path, capsys, kind, make):
    root, gone = make(tmp_path / "seq")
    gone.unlink()
    base = ["sources", "inspect", *_sets(f"source.type={kind}", f"source.path={root}")]
    rc, _, err = _cli(capsys, [*base, "--json"])
    assert rc == 1 and "frame 2" in err and str(gone) in err and "colour image" in err
    assert "on_error=skip" in err

    rc, out, err = _cli(capsys, [*base, *_sets("source.on_error=skip"), "--json"])
    assert rc == 0
    info = json.loads(out)
    assert info["frames"] == 4 and info["missing_files"] == 1
    assert info["missing_examples"][0]["file"] == str(gone)
    assert info["missing_examples"][0]["frame"].startswith("frame 2")
    assert info["skipped"] == 1 and str(gone) in info["skipped_examples"][0]["reason"]
    assert str(gone) in err  # the warning names it too

    rc, out, _ = _cli(capsys, [*base, *_sets("source.on_error=skip")])
    assert rc == 0 and "missing: frame 2" in out and str(gone) in out


def test_missing_frames_are_left_out_not_renumbered_into_the_wrong_pose(tmp_path):
    from gsg_plugins.sources.sevenscenes import SevenScenesConfig, SevenScenesSource

    root = make_sevenscenes(tmp_path / "seq", n=5)
    (root / "frame-000001.color.png").unlink()
    (root / "frame-000003.depth.png").unlink()
    src = SevenScenesSource(SevenScenesConfig(path=root, on_error="skip"))
    frames = list(src)
    assert [Path(f.name).name for f in frames] == [f"frame-00000{k}.color.png" for k in (0, 2, 4)]
    for f, k in zip(frames, (0, 2, 4), strict=True):
        np.testing.assert_allclose(f.pose, _pose(k), atol=1e-9)
        assert f.timestamp == pytest.approx(k / 30.0)
    assert src.skips.count == 2 and [m[0] for m in src.missing] == ["frame 1", "frame 3"]
    # a selection that avoids the damaged frames is fine with on_error raise
    assert len(SevenScenesSource(SevenScenesConfig(path=root, start=4))) == 1


def test_many_missing_frames_are_summarised(tmp_path):
    from gsg_core.errors import SourceError
    from gsg_plugins.sources.scannet import ScanNetConfig, ScanNetSource

    root = make_scannet(tmp_path / "scene", n=5)
    for k in range(5, 9):  # frames 5-8: copies of frame 0
        for sub, ext in (("color", "png"), ("depth", "png"), ("pose", "txt")):
            shutil.copy(root / sub / f"0.{ext}", root / sub / f"{k}.{ext}")
    for k in range(1, 8):
        (root / "depth" / f"{k}.png").unlink()
    with pytest.raises(SourceError) as info:
        ScanNetSource(ScanNetConfig(path=root))
    msg = str(info.value)
    assert "7 frame(s)" in msg and "and 2 more" in msg
    assert "frame 1: depth image not found" in msg and str(root / "depth" / "1.png") in msg
    assert "frame 6" not in msg
