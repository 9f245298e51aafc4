"""gsg bench render: the standard scene is the one the issue defines, and the command reports."""

from __future__ import annotations

import json
import math

import torch

from gsg_core.bench.render import bench_render, standard_scene
from gsg_core.cli.main import main
from gsg_core.registry import default_registry


def test_standard_scene_matches_its_definition() -> None:
    g, cam = standard_scene(4000, 640, 480, seed=0)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (512.0, 512.0, 320.0, 240.0)
    z = g.means[:, 2]
    assert 2.0 <= float(z.min()) and float(z.max()) <= 6.0
    u = cam.fx * g.means[:, 0] / z + cam.cx
    v = cam.fy * g.means[:, 1] / z + cam.cy
    assert -0.05 * 640 - 1e-3 <= float(u.min()) and float(u.max()) <= 1.05 * 640 + 1e-3
    assert -0.05 * 480 - 1e-3 <= float(v.min()) and float(v.max()) <= 1.05 * 480 + 1e-3
    s_px = g.log_radii.exp() * cam.fx / z
    assert 1.0 - 1e-4 <= float(s_px.min()) and float(s_px.max()) <= 6.0 + 1e-4
    assert abs(float(torch.log(s_px).mean()) - math.log(6.0) / 2) < 0.05  # log-uniform
    assert -1.0 <= float(g.features.min()) and float(g.colors.max()) <= 1.0
    again, _ = standard_scene(4000, 640, 480, seed=0)
    assert torch.equal(g.means, again.means)
    # the same view at every resolution: only the camera changes
    small, cam2 = standard_scene(4000, 320, 240, seed=0)
    assert torch.equal(small.means, g.means) and cam2.fx == 256.0


def test_bench_reports_times_and_pairs() -> None:
    reg = default_registry()
    r = reg.create(
        "renderer", "torch_reference", reg.get("renderer", "torch_reference").config_cls()
    )
    res = bench_render(r, 300, 48, 32, repeats=1)
    assert res.backend == "torch_reference" and res.ms_forward_backward >= res.ms_forward > 0
    assert res.peak_rss_mb > 0 and res.threads >= 1


def test_cli_json(capsys) -> None:
    rc = main(
        [
            "bench",
            "render",
            "--backend",
            "torch_reference",
            "--gaussians",
            "200",
            "--width",
            "32",
            "--height",
            "24",
            "--repeats",
            "1",
            "--json",
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["gaussians"] == 200 and d["width"] == 32 and "ms_forward_backward" in d
