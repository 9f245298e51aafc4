"""The ``rerun`` viewer: a tiny run written to a .rrd recording, read back with rerun's own reader
and checked against what the run-phase hooks carried; its config errors."""

from __future__ import annotations

import importlib.util
import socket
import subprocess
import time
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from gsg_core import hookimpl
from gsg_core.cli.main import main
from gsg_core.config import load_run_config
from gsg_core.errors import ConfigError
from gsg_core.graph import scene_graph as sg
from gsg_core.io.store import GRAPH, load_map
from gsg_core.registry import default_registry
from gsg_core.run import run_mapping
from gsg_core.types import Camera

PER_FRAME = (
    ("/world/camera", "Transform3D"),
    ("/world/camera", "Pinhole"),
    ("/world/camera/rgb", "Image"),
    ("/world/camera/depth", "DepthImage"),
    ("/world/trajectory", "LineStrips3D"),
    ("/world/gaussians", "Points3D"),
    ("/world/objects", "Boxes3D"),
    ("/stats/gaussians", "Scalars"),
    ("/stats/objects", "Scalars"),
)
"""What the viewer logs once per frame (with ``every`` = 1)."""

TINY = ["source.width=64", "source.height=48", "source.frames=3", "mapping.final_iterations=2"]


@pytest.fixture
def rrd_reader():
    """rerun.chunk.RrdReader; skips when rerun-sdk (or its reader) is not installed."""
    pytest.importorskip("rerun", reason="rerun-sdk is not installed (pip install 'gsg[rerun]')")
    try:
        from rerun.chunk import RrdReader
    except ImportError:
        pytest.skip("this rerun-sdk has no rerun.chunk.RrdReader to read a .rrd back")
    return RrdReader


def rerun_binary() -> Path:
    """The rerun viewer program that rerun-sdk ships (``rerun_cli/rerun``, which the ``rerun``
    script starts as a child); skips when it is absent."""
    spec = importlib.util.find_spec("rerun_cli")
    exe = Path(spec.origin).parent / "rerun" if spec is not None and spec.origin else None
    if exe is None or not exe.is_file():
        pytest.skip("rerun-sdk's viewer program (rerun_cli/rerun) is not installed")
    return exe


def read_recording(reader_cls, path: Path) -> dict[tuple[str, str], list[dict]]:
    """(entity path, archetype) -> its rows in frame order, each {"frame": int | None, "time":
    seconds | None, "<component>": value} as rerun's reader gives them back (static rows have no
    frame or time)."""
    rows: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for chunk in reader_cls(path).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        blank = [None] * len(batch)
        frame = batch.column("frame").to_pylist() if "frame" in names else blank
        ns = batch.column("time").cast("int64").to_pylist() if "time" in names else blank
        time = [None if t is None else t * 1e-9 for t in ns]
        comps = {c: batch.column(c).to_pylist() for c in names if ":" in c}
        for i in range(len(batch)):
            by_arch: dict[str, dict] = defaultdict(dict)
            for col, values in comps.items():
                if values[i] is not None:
                    arch, comp = col.split(":", 1)
                    by_arch[arch][comp] = values[i]
            for arch, found in by_arch.items():
                rows[(chunk.entity_path, arch)].append(
                    {"frame": frame[i], "time": time[i], **found}
                )
    for r in rows.values():
        r.sort(key=lambda x: -1 if x["frame"] is None else x["frame"])
    return dict(rows)


class Recorder:
    """What the hooks carried, to check the recording against."""

    def __init__(self) -> None:
        self.frames: list[dict] = []
        self.snapshots: list = []

    @hookimpl
    def gsg_frame_done(self, frame_index, timestamp, pose, camera, n_gaussians):
        self.frames.append({"index": frame_index, "timestamp": timestamp,
                            "pose": np.array(pose), "K": camera.K, "n": n_gaussians})  # fmt: skip

    @hookimpl
    def gsg_map_snapshot(self, snapshot):
        self.snapshots.append(snapshot)


def labelled_objects(snapshot) -> list[str]:
    """Labels of the snapshot's objects that own Gaussians, in id order."""
    used = set(snapshot.gaussians.object_ids.unique().tolist())
    return [snapshot.objects[i].label for i in snapshot.objects.ids() if i in used]


@pytest.mark.slow
def test_a_run_recording_holds_camera_images_map_and_graph(tmp_path, rrd_reader):
    rrd, out = tmp_path / "rec" / "run.rrd", tmp_path / "map"
    config = load_run_config(
        None, [*TINY, "viewer.type=rerun", f"viewer.path={rrd}", "viewer.every=1"]
    )
    rec = Recorder()
    run_mapping(config, out, listeners=(rec,))
    data = read_recording(rrd_reader, rrd)
    frames = [f["index"] for f in rec.frames]
    assert frames == [0, 1, 2] and [s.frame_index for s in rec.snapshots] == frames

    for entity, arch in PER_FRAME:
        assert [r["frame"] for r in data[(entity, arch)]] == frames, (entity, arch)
    assert data[("/world", "ViewCoordinates")][0]["frame"] is None  # static
    stamps = [r["time"] for r in data[("/world/camera/rgb", "Image")]]
    assert np.allclose(
        stamps, [f["timestamp"] for f in rec.frames], atol=1e-6
    )  # timedeltas keep microseconds

    for row, f in zip(data[("/world/camera", "Transform3D")], rec.frames, strict=True):
        assert np.allclose(row["translation"][0], f["pose"][:3, 3], atol=1e-5)
        # rerun stores a 3x3 matrix column-major
        assert np.allclose(np.reshape(row["mat3x3"][0], (3, 3)).T, f["pose"][:3, :3], atol=1e-5)
    for row, f in zip(data[("/world/camera", "Pinhole")], rec.frames, strict=True):
        assert np.allclose(np.reshape(row["image_from_camera"][0], (3, 3)).T, f["K"])
        assert row["resolution"][0] == [64.0, 48.0]
    assert all(r["meter"] == [1.0] for r in data[("/world/camera/depth", "DepthImage")])
    path = data[("/world/trajectory", "LineStrips3D")][-1]["strips"][0]
    assert np.allclose(path, [f["pose"][:3, 3] for f in rec.frames], atol=1e-5)
    assert [r["scalars"] for r in data[("/stats/gaussians", "Scalars")]] == [
        [float(f["n"])] for f in rec.frames
    ]

    # every frame's map: all of its Gaussians (below max_points), its objects with labels
    points = data[("/world/gaussians", "Points3D")]
    for row, snap in zip(points, rec.snapshots, strict=True):
        assert len(row["positions"]) == len(row["colors"]) == len(row["radii"])
        assert len(row["positions"]) == len(snap.gaussians)
        assert np.allclose(row["positions"], snap.gaussians.means.numpy(), atol=1e-6)
    for row, snap in zip(data[("/world/objects", "Boxes3D")], rec.snapshots, strict=True):
        assert row["labels"] == labelled_objects(snap)
        assert len(row["centers"]) == len(row["half_sizes"]) == len(row["labels"])
    assert len(data[("/world/objects", "Boxes3D")][-1]["labels"]) >= 2

    # the final scene graph: one box per object node, one segment per 'on' edge
    graph = sg.load_graph(out / GRAPH)
    (boxes,) = data[("/world/graph/objects", "Boxes3D")]
    assert boxes["frame"] == 2
    assert len(boxes["labels"]) == len(sg.object_ids(graph)) == len(load_map(out).objects)
    assert all(lbl.endswith(("(Asset)", "(Ordinary)", "(Standalone)")) for lbl in boxes["labels"])
    (on,) = data[("/world/graph/on", "LineStrips3D")]
    edges = sorted(sg.on_edges(graph))
    assert len(on["strips"]) == len(edges)
    for strip, (child, asset) in zip(on["strips"], edges, strict=True):
        assert np.allclose(strip, [sg.node(graph, child).center, sg.node(graph, asset).center],
                           atol=1e-5)  # fmt: skip
    texts = [r["text"][0] for r in data[("/log", "TextLog")]]
    assert texts[0].startswith("gsg run") and texts[-1].startswith("gsg finished")


@pytest.mark.slow
def test_gsg_run_cli_caps_points_logs_every_n_frames_and_rerun_verifies_the_file(
    tmp_path, rrd_reader
):
    rrd = tmp_path / "run.rrd"
    overrides = [*TINY, "viewer.type=rerun", f"viewer.path={rrd}", "viewer.every=5",
                 "viewer.max_points=500"]  # fmt: skip
    rc = main(["-q", "run", *[a for o in overrides for a in ("--set", o)],
               "--out", str(tmp_path / "map")])  # fmt: skip
    assert rc == 0
    data = read_recording(rrd_reader, rrd)
    assert [r["frame"] for r in data[("/world/camera/rgb", "Image")]] == [0, 1, 2]
    points = data[("/world/gaussians", "Points3D")]
    assert [r["frame"] for r in points] == [0, 2]  # the first of every 5 frames, and the last
    assert [len(r["positions"]) for r in points] == [500, 500]
    assert [r["frame"] for r in data[("/world/objects", "Boxes3D")]] == [0, 2]
    exe = rerun_binary()
    proc = subprocess.run([str(exe), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def test_change_events_become_text_entries_and_markers_at_their_frame(tmp_path, rrd_reader):
    from gsg_plugins.viewers.rerun import RerunViewerConfig

    rrd = tmp_path / "events.rrd"
    viewer = default_registry().create("viewer", "rerun", RerunViewerConfig(path=str(rrd)))
    events = [
        {"type": "disappeared", "object_id": 3, "label": "cup", "center": [1.0, 2.0, 0.5],
         "frame": 4, "timestamp": 0.4},
        {"type": "moved", "object_id": 5, "label": "chair", "center": [0.0, 1.0, 0.0],
         "previous_center": [2.0, 1.0, 0.0], "frame": 7, "timestamp": 0.7},
    ]  # fmt: skip
    for e in events:
        viewer.gsg_change_event(event=e)
    viewer.gsg_run_finished(out="m", ok=False)
    viewer.close()
    data = read_recording(rrd_reader, rrd)
    log = data[("/changes", "TextLog")]
    assert [r["frame"] for r in log] == [4, 7]
    assert log[0]["text"] == ["disappeared: cup (object 3) at (1.00, 2.00, 0.50)"]
    assert log[1]["text"] == [
        "moved: chair (object 5) from (2.00, 1.00, 0.00) at (0.00, 1.00, 0.00)"
    ]
    (failed,) = data[("/log", "TextLog")]
    assert failed["level"] == ["ERROR"] and failed["text"][0].startswith("gsg failed")
    for k, e in enumerate(events):
        (marker,) = data[(f"/world/changes/{k}", "Points3D")]
        assert marker["frame"] == e["frame"] and np.allclose(marker["positions"], [e["center"]])
        assert marker["labels"] == [f"{e['type']} {e['label']}"]


def test_points_are_subsampled_evenly_with_clipped_colours():
    import torch

    from gsg_core.gaussians import Gaussians
    from gsg_plugins.viewers.rerun import gaussian_points

    n = 10
    means = torch.arange(3 * n, dtype=torch.float32).reshape(n, 3)
    colors = torch.full((n, 3), 0.5)
    colors[0] = torch.tensor([1.5, -0.2, 0.5])  # colours are not clamped while optimising
    g = Gaussians(means, torch.log(torch.full((n,), 0.02)), torch.zeros(n), colors,
                  torch.zeros(n, 3), torch.zeros(n, dtype=torch.int64))  # fmt: skip
    pos, rgb, radii = gaussian_points(g, 4)
    assert np.array_equal(pos, means.numpy()[[0, 3, 6, 9]])
    assert rgb[0].tolist() == [255, 0, 128] and np.allclose(radii, 0.02)
    assert len(gaussian_points(g, 10)[0]) == 10 and len(gaussian_points(g, 50)[0]) == 10


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        ([], ["viewer.path", "viewer.spawn", "viewer.connect", "none"]),
        (["viewer.path=a.rrd", "viewer.connect=rerun+http://127.0.0.1:9876/proxy"],
         ["viewer.path and viewer.connect"]),
        (["viewer.spawn=true", "viewer.path=a.rrd"], ["viewer.path and viewer.spawn"]),
        (["viewer.connect=127.0.0.1:9876"],
         ["viewer.connect", "'127.0.0.1:9876'", "rerun+http://"]),
        (["viewer.path=a.rrd", "viewer.every=0"], ["viewer.every must be >= 1"]),
        (["viewer.path=a.rrd", "viewer.max_points=0"], ["viewer.max_points must be >= 1"]),
    ],
)  # fmt: skip
def test_config_errors_name_the_viewer_keys(overrides, named):
    with pytest.raises(ConfigError) as exc:
        load_run_config(None, ["viewer.type=rerun", *[f"{o}" for o in overrides]])
    for text in named:
        assert text in str(exc.value)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
    except OSError:
        return False
    return True


def _wait_for(ready, process: subprocess.Popen, seconds: float = 60.0) -> bool:
    """Poll ``ready()`` every 0.2 s until it holds, ``process`` exits, or ``seconds`` pass."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and process.poll() is None:
        if ready():
            return True
        time.sleep(0.2)
    return bool(ready())


def test_connect_streams_to_a_running_rerun_server(tmp_path, rrd_reader):
    """``viewer.connect``: the frames reach a rerun process listening on 127.0.0.1, which saves
    what it receives."""
    from gsg_plugins.viewers.rerun import RerunViewerConfig

    exe = rerun_binary()
    port, got = _free_port(), tmp_path / "received.rrd"
    cmd = [str(exe), "--bind", "127.0.0.1", "--port", str(port), "--save", str(got)]

    def received() -> dict:
        with warnings.catch_warnings():  # a file the server has not finished has no footer
            warnings.simplefilter("ignore")
            return read_recording(rrd_reader, got) if got.is_file() else {}

    with open(tmp_path / "server.log", "w") as server_log:
        server = subprocess.Popen(cmd, stdout=server_log, stderr=subprocess.STDOUT)
    try:
        assert _wait_for(lambda: _listening(port), server), (tmp_path / "server.log").read_text()
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        viewer = default_registry().create("viewer", "rerun", RerunViewerConfig(connect=url))
        cam = Camera(fx=50.0, fy=50.0, cx=16.0, cy=12.0, width=32, height=24)
        for k in range(2):
            pose = np.eye(4)
            pose[:3, 3] = [0.1 * k, 0.0, 1.0]
            viewer.gsg_frame_done(frame_index=k, n_gaussians=10 * k, n_objects=k,
                                  timestamp=0.5 * k, pose=pose,
                                  rgb=np.zeros((24, 32, 3), np.uint8),
                                  depth=np.ones((24, 32), np.float32), camera=cam)  # fmt: skip
        viewer.close()
        assert _wait_for(lambda: len(received().get(("/stats/objects", "Scalars"), [])) == 2,
                         server), (tmp_path / "server.log").read_text()  # fmt: skip
    finally:
        server.terminate()
        try:
            server.wait(timeout=60)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=10)
    data = received()
    assert [r["frame"] for r in data[("/world/camera/rgb", "Image")]] == [0, 1]
    assert [r["scalars"] for r in data[("/stats/gaussians", "Scalars")]] == [[0.0], [10.0]]
    last = data[("/world/trajectory", "LineStrips3D")][-1]
    assert np.allclose(last["strips"][0], [[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])


def test_an_unwritable_recording_path_is_a_config_error_naming_viewer_path(tmp_path, rrd_reader):
    from gsg_plugins.viewers.rerun import RerunViewerConfig

    (tmp_path / "file").write_text("not a folder")
    bad = tmp_path / "file" / "run.rrd"
    with pytest.raises(ConfigError, match=r"viewer\.path: cannot write .*run\.rrd"):
        default_registry().create("viewer", "rerun", RerunViewerConfig(path=str(bad)))


def test_cli_reports_a_viewer_config_error_with_exit_code_2(tmp_path, capsys):
    rc = main(["run", "--set", "viewer.type=rerun", "--out", str(tmp_path / "m")])
    assert rc == 2
    assert "viewer.path" in capsys.readouterr().err
