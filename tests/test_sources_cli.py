"""gsg sources inspect and gsg record through the CLI entry point, on generated datasets."""

from __future__ import annotations

import json
import re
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


# ----------------------------------------------------------------------- the inspect schema

DOC = Path(__file__).resolve().parents[1] / "docs" / "sources.md"
_TYPES = {
    "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "str": lambda v: isinstance(v, str),
    "bool": lambda v: isinstance(v, bool),
    "list": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
    "null": lambda v: v is None,
}


def documented_schema() -> dict[str, list[str]]:
    """{key path: allowed types} from the table of docs/sources.md's inspect section: a path is
    a top-level key, ``a.b`` a key of object ``a``, ``a[]`` the items of list ``a``."""
    text = DOC.read_text(encoding="utf-8")
    section = text.split("## What `gsg sources inspect` prints", 1)[1].split("\n## ", 1)[0]
    schema = {}
    for line in section.splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        if len(cells) != 3 or not re.fullmatch(r"`[^`]+`", cells[0]):
            continue
        types = [t.strip() for t in cells[1].split("\\|")]
        assert all(t in _TYPES for t in types), line
        schema[cells[0].strip("`")] = types
    return schema


def walk(value, path: str = ""):
    """(path, value) of every key and list item of an inspect result, depth first."""
    if isinstance(value, dict):
        for k, v in value.items():
            p = f"{path}.{k}" if path else k
            yield p, v
            yield from walk(v, p)
    elif isinstance(value, list):
        for v in value:
            yield f"{path}[]", v
            yield from walk(v, f"{path}[]")


def _source_cases(tmp_path: Path) -> dict[str, list[list[str]]]:
    """--set arguments of inspect runs covering every source plugin and what it can report."""
    from test_sources_datasets import make_scannet, make_sevenscenes, make_tum
    from test_sources_mcap import write_basic, write_unaligned

    replica = make_replica(tmp_path / "replica", n=4)
    (replica / "results" / "depth000002.png").unlink()
    damaged = write_basic(tmp_path / "damaged.mcap", n=8, no_pose=(), chunk_size=2048)
    damaged.write_bytes(damaged.read_bytes()[: int(damaged.stat().st_size * 0.55)])
    cases = {
        "replica": [[f"source.path={replica}", "source.on_error=skip", "source.resize=[16,12]"]],
        "scannet": [[f"source.path={make_scannet(tmp_path / 'scannet', inf_at=(1,))}"]],
        "tum": [[f"source.path={make_tum(tmp_path / 'rgbd_dataset_freiburg1_x')[0]}"]],
        "sevenscenes": [[f"source.path={make_sevenscenes(tmp_path / 'seq-01')}"]],
        "synthetic": [
            [
                "source.preset=small",
                "source.frames=2",
                "source.width=32",
                "source.height=24",
                "source.workers=1",
            ]
        ],  # fmt: skip
        "mcap": [
            [f"source.path={write_basic(tmp_path / 'basic.mcap')}"],
            [f"source.path={write_unaligned(tmp_path / 'unaligned.mcap', tf=True)}"],
            [f"source.path={damaged}"],
        ],
    }
    try:
        from gsg_plugins.sources._librealsense import load_pyrealsense2

        load_pyrealsense2()
    except ImportError:
        return cases
    from test_sources_realsense import make_recording

    rec = make_recording(tmp_path / "rec.db3")
    cases["realsense_bag"] = [[f"source.path={rec}"], [f"source.path={rec}", "source.use_pipeline=true",
                              "source.timeout_ms=500"]]  # fmt: skip
    return cases


def test_inspect_prints_only_documented_keys_of_the_documented_types(
    tmp_path: Path, capsys
) -> None:
    from gsg_core.registry import default_registry

    schema = documented_schema()
    assert {"frames", "depth[].valid_fraction", "depth_registration.mode"} <= set(schema)
    cases = _source_cases(tmp_path)
    reg = default_registry()
    live_only = {n for n in reg.names("source") if n == "realsense"}  # needs a camera
    missing = set(reg.names("source")) - set(cases) - live_only
    if "realsense_bag" in missing and not reg.get("source", "realsense_bag").available().ok:
        missing.discard("realsense_bag")
    assert not missing, f"no inspect schema case for source(s) {sorted(missing)}"
    seen: set[str] = set()
    for name, runs in cases.items():
        for sets in runs:
            argv = ["sources", "inspect", "--set", f"source.type={name}"]
            for s in sets:
                argv += ["--set", s]
            rc, info, err = _run(capsys, [*argv, "--sample", "2", "--json"])
            assert rc == 0, (name, sets, err)
            for path, value in walk(info):
                assert path in schema, f"{name}: inspect prints {path!r}, not in docs/sources.md"
                ok = any(_TYPES[t](value) for t in schema[path])
                assert ok, f"{name}: {path} = {value!r} is not {' | '.join(schema[path])}"
                seen.add(path)
    top = {p for p in schema if "." not in p and "[" not in p}
    assert top <= seen, f"documented but never printed: {sorted(top - seen)}"
