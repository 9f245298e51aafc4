"""gsg sources inspect and gsg record through the CLI entry point, on generated datasets."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from test_sources_replica import _pose, make_replica  # noqa: E402

from gsg_core.cli.main import main  # noqa: E402


def _run(capsys, argv: list[str]) -> tuple[int, dict | None, str]:
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, (json.loads(cap.out) if "--json" in argv and rc == 0 else None), cap.err


def test_inspect_replica_json(tmp_path: Path, capsys) -> None:
    root = make_replica(tmp_path / "s", n=6)
    (root / "results" / "depth000003.png").unlink()
    rc, info, _ = _run(
        capsys,
        [
            "sources",
            "inspect",
            "--set",
            "source.type=replica",
            "--set",
            f"source.path={root}",
            "--set",
            "source.on_error=skip",
            "--sample",
            "6",
            "--json",
        ],
    )
    assert rc == 0
    assert info["source"] == "replica" and info["frames"] == 5  # frame 3 has no depth
    assert info["resolution"] == [32, 24] and info["intrinsics"]["fx"] == 20.0
    assert info["depth_scale"] == 6553.5
    assert info["pose_source"] == "ground_truth"
    np.testing.assert_allclose(info["first_pose"]["matrix"], _pose(0), atol=1e-9)
    np.testing.assert_allclose(info["last_pose"]["matrix"], _pose(5), atol=1e-9)
    lo, hi = info["depth_range"]
    # the ramp of make_replica: 0.5 + 0.1 x + 0.05 y + 0.2 k, hole at (0, 0); the first and last frames sampled
    assert lo == pytest.approx(0.55, abs=1e-3) and hi == pytest.approx(5.75, abs=1e-3)
    assert info["gaps"] == []
    # frame 3 has no depth: left out of the source (on_error skip) and reported as missing
    assert info["missing_files"] == 1 and "depth000003.png" in str(info["missing_examples"][0])


def test_inspect_reports_config_errors(tmp_path: Path, capsys) -> None:
    rc, _, err = _run(capsys, ["sources", "inspect", "--set", "source.type=replica", "--json"])
    assert rc == 2 and "source.path" in err
    rc, _, err = _run(capsys, ["sources", "inspect", "--set", "source.type=replica", "--set",
                               f"source.path={tmp_path}", "--json"])  # fmt: skip
    assert rc == 1 and "results" in err


def test_record_replica_into_mcap_and_replay(tmp_path: Path, capsys) -> None:
    pytest.importorskip("mcap_ros2")
    root = make_replica(tmp_path / "s", n=4)
    out = tmp_path / "rec.mcap"
    rc, res, _ = _run(
        capsys,
        [
            "record",
            "--out",
            str(out),
            "--frames",
            "3",
            "--set",
            "source.type=replica",
            "--set",
            f"source.path={root}",
            "--set",
            "source.poses=odometry",
            "--json",
        ],
    )
    assert rc == 0 and res["frames"] == 3 and out.is_file()
    rc, info, _ = _run(
        capsys,
        [
            "sources",
            "inspect",
            "--set",
            "source.type=mcap",
            "--set",
            f"source.path={out}",
            "--json",
        ],
    )
    assert rc == 0 and info["frames"] == 3 and info["frames_with_pose"] == 3
    assert info["intrinsics"] == {"fx": 20.0, "fy": 21.0, "cx": 16.0, "cy": 12.0}
    np.testing.assert_allclose(info["last_pose"]["matrix"], _pose(2), atol=1e-9)
    assert info["pose_source"] == "odometry"
