"""`gsg detect` and `gsg bench perception` on a PNG the test writes, with the tiny models."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml
from perception_fakes import build_sam, build_tiny_clip, build_yolo_world, synthetic_rgb

from gsg_core.cli.main import main

pytest.importorskip("onnxruntime")

RECT = (40, 30, 80, 60)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    rgb = synthetic_rgb(120, 160, RECT)
    png = d / "scene.png"
    cv2.imwrite(str(png), rgb[:, :, ::-1])
    yw = build_yolo_world(d / "yw.onnx", ["cup", "table"])
    enc, dec = build_sam(d / "sam", "sam")
    config = {
        # the source is not used when an image is given; tum resolves without the default source
        "source": {"type": "tum", "path": str(d / "unused")},
        "detector": {"type": "yolo_world", "model": str(yw), "score_threshold": 0.3},
        "segmenter": {"type": "sam", "encoder": str(enc), "decoder": str(dec)},
        "embedder": {"type": "label_text", "dim": 64},
    }
    cfg = d / "models.yaml"
    cfg.write_text(yaml.safe_dump(config))
    return d, png, cfg, rgb


def test_detect_json_and_overlay(setup, capsys):
    d, png, cfg, rgb = setup
    out = d / "overlay.png"
    assert main(["detect", str(png), "-c", str(cfg), "--json", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["size"] == [160, 120]
    labels = [r["label"] for r in res["detections"]]
    # the fixed 'table' box lies on the dark background: SAM finds nothing there, so it is dropped
    assert labels == ["cup"]
    (cup,) = res["detections"]
    np.testing.assert_allclose(cup["box"], RECT, atol=2)
    assert abs(cup["mask_area"] - 40 * 30) < 150
    assert cup["feature_norm"] == pytest.approx(1.0, abs=1e-5) and cup["feature_dim"] == 64
    assert res["components"]["detector"]["type"] == "yolo_world"
    assert set(res["times_ms"]) == {"detector", "segmenter", "masks", "embedder", "total"}
    over = cv2.imread(str(out))[:, :, ::-1]
    assert over.shape == rgb.shape
    inside = (slice(RECT[1] + 5, RECT[3] - 5), slice(RECT[0] + 5, RECT[2] - 5))
    assert np.abs(over[inside].astype(int) - rgb[inside]).mean() > 20  # tinted by the mask
    assert np.array_equal(over[100:, 120:], rgb[100:, 120:])  # untouched far away


def test_detect_text_output_and_no_clean(setup, capsys):
    _, png, cfg, _ = setup
    assert main(["detect", str(png), "-c", str(cfg), "--no-clean"]) == 0
    text = capsys.readouterr().out
    assert "1 detections" not in text and "cup" in text and "table" in text  # the empty mask stays
    assert "mask 0 px" in text


def test_detect_missing_model_is_a_clear_error(setup, capsys):
    _, png, cfg, _ = setup
    rc = main(["detect", str(png), "-c", str(cfg), "--set", "segmenter.decoder=/no/dec.onnx"])
    err = capsys.readouterr().err
    assert rc == 1 and "/no/dec.onnx" in err and "docs/models.md" in err
    rc = main(["detect", str(png.with_name("missing.png")), "-c", str(cfg)])
    assert rc == 1 and "missing.png" in capsys.readouterr().err


def test_bench_perception_json(setup, capsys):
    _, png, cfg, _ = setup
    args = [
        "bench",
        "perception",
        "-c",
        str(cfg),
        "--image",
        str(png),
        "--frames",
        "3",
        "--warmup",
        "1",
        "--json",
    ]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frames"] == 3 and res["warmup"] == 1 and res["image_size"] == [160, 120]
    assert res["detections_per_frame"] == 1.0
    assert set(res["stages"]) == {"detector", "segmenter", "masks", "embedder", "total"}
    assert res["stages"]["total"]["mean_ms"] > 0 and res["fps"] > 0
    assert res["frames_from"] == {"images": [str(png)]}


@pytest.mark.slow
def test_detect_through_the_installed_cli_with_clip(setup, tmp_path):
    pytest.importorskip("open_clip")
    _, png, cfg, _ = setup
    cfg_json, ckpt = build_tiny_clip(tmp_path / "clip")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gsg_core.cli.main",
            "detect",
            str(png),
            "-c",
            str(cfg),
            "--set",
            "embedder.type=clip",
            "--set",
            f"embedder.model_name={cfg_json.stem}",
            "--set",
            f"embedder.pretrained={ckpt}",
            "--set",
            f"embedder.model_config={cfg_json}",
            "--set",
            "embedder.device=cpu",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)  # exactly one JSON object on stdout
    (cup,) = res["detections"]
    assert cup["feature_dim"] == 32 and cup["feature_norm"] == pytest.approx(1.0, abs=1e-5)
