"""The NICE-SLAM Replica layout on disk: file names, the depth scale, and the one reader and writer
of every file. ``gsg synth`` writes it (:func:`write_replica_sequence`), the ``replica`` source
plugin reads its frames, and ``gsg eval`` / the benchmarks read its ground truth::

    DIR/results/frame000000.jpg      RGB, JPEG quality 95, 4:4:4 chroma
    DIR/results/depth000000.png      uint16, metres x DEPTH_SCALE (0 = invalid)
    DIR/traj.txt                     one camera-to-world 4x4 per line, row-major, 16 numbers
    DIR/traj_odometry.txt            (only with pose noise) the perturbed poses the source streams
    DIR/cam_params.json              {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}
    DIR/instances/inst000000.png     uint16 object id per pixel (0 = room)
    DIR/instances/objects.json       {"<id>": {"label", "category", "parent", "center",
                                               "bbox_min", "bbox_max"}}
    DIR/gt/semantic_points.npz       points [M,3] f32, object_ids [M] i32, labels [M] i32,
                                     class_names [C]
    DIR/gt/changes.json              [{"type", "object_id", "label", "before_center",
                                       "after_center"}]
    DIR/queries.jsonl                {"query", "type": "hierarchical"|"simple",
                                      "kind": "descriptive"|"affordance"|"negation",
                                      "targets": [ids]}

Frame numbers count from 0; line k of traj.txt is the pose of frame k. ``queries.jsonl`` is read by
:func:`gsg_core.evaluation.retrieval.load_queries` (the format ``gsg eval retrieval`` takes).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gsg_core.errors import ShapeError, SourceError
from gsg_core.ground_truth import (
    RetrievalQuery,
    SceneChange,
    SceneGroundTruth,
    SceneObject,
    SemanticPoints,
    make_language_queries,
    support_from_parents,
)
from gsg_core.io.atomic import atomic_replace_dir, atomic_write_text, atomic_write_with
from gsg_core.io.outputs import SEQUENCE_KIND
from gsg_core.types import Camera, Frame

RESULTS = "results"
"""Folder of the colour and depth images."""
INSTANCES = "instances"
"""Folder of the instance images and objects.json."""
TRAJ = "traj.txt"
TRAJ_ODOMETRY = "traj_odometry.txt"
CAM_PARAMS = "cam_params.json"
OBJECTS = "instances/objects.json"
SEMANTIC_POINTS = "gt/semantic_points.npz"
CHANGES = "gt/changes.json"
QUERIES = "queries.jsonl"

DEPTH_SCALE = 6553.5
"""Depth PNG units per metre: a stored value v is v / 6553.5 metres (one unit is about 0.15 mm,
the largest value 65535 is 10 m); 0 marks an invalid pixel. cam_params.json's "scale" is this."""

JPEG_QUALITY = 95
"""Quality of the colour JPEGs :func:`write_replica_sequence` writes."""

NICE_SLAM_CAMERA = Camera(600.0, 600.0, 599.5, 339.5, 1200, 680)
"""The camera of NICE-SLAM's Replica download (pixels), for a folder without cam_params.json."""

_COLOR_RE = re.compile(r"^frame(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)
_DEPTH_RE = re.compile(r"^depth(\d+)\.png$", re.IGNORECASE)


# -- frame files ----------------------------------------------------------------------------------


def color_path(root: Path, number: int, ext: str = ".jpg") -> Path:
    return Path(root) / RESULTS / f"frame{number:06d}{ext}"


def depth_path(root: Path, number: int) -> Path:
    return Path(root) / RESULTS / f"depth{number:06d}.png"


def instance_path(root: Path, number: int) -> Path:
    return Path(root) / INSTANCES / f"inst{number:06d}.png"


def scan_results(root: Path) -> tuple[dict[int, Path], dict[int, Path]]:
    """The colour images and the depth images of ``root/results``, each {frame number: path} in
    number order. SourceError when the folder does not exist."""
    results = Path(root) / RESULTS
    if not results.is_dir():
        raise SourceError(f"folder not found: {results} (expected results/frame*.jpg)")
    colors: dict[int, Path] = {}
    depths: dict[int, Path] = {}
    for p in results.iterdir():
        if m := _COLOR_RE.match(p.name):
            colors[int(m.group(1))] = p
        elif m := _DEPTH_RE.match(p.name):
            depths[int(m.group(1))] = p
    return dict(sorted(colors.items())), dict(sorted(depths.items()))


def depth_to_png16(depth: np.ndarray, scale: float = DEPTH_SCALE) -> np.ndarray:
    """[H,W] metres -> uint16 units (rounded; beyond 65535 units and invalid -> 0)."""
    d = np.asarray(depth, dtype=np.float64)
    v = np.round(d * scale)
    v = np.where(np.isfinite(v) & (v > 0) & (v <= 65535), v, 0)
    return v.astype(np.uint16)


# -- cam_params.json ------------------------------------------------------------------------------


def find_cam_params(root: Path) -> Path | None:
    """``root/cam_params.json``, else the one a folder up (NICE-SLAM's download), else None."""
    for p in (Path(root) / CAM_PARAMS, Path(root).parent / CAM_PARAMS):
        if p.is_file():
            return p
    return None


def write_cam_params(path: str | Path, camera: Camera, scale: float = DEPTH_SCALE) -> Path:
    body = {
        "camera": {
            "w": camera.width,
            "h": camera.height,
            "fx": camera.fx,
            "fy": camera.fy,
            "cx": camera.cx,
            "cy": camera.cy,
            "scale": scale,
        }
    }
    return atomic_write_text(path, json.dumps(body, indent=1))


def _number(cam: dict, key: str, path: Path, want: str) -> float:
    """``cam[key]`` checked to be ``want`` ('a positive integer', 'a positive number' or
    'a number'); SourceError naming ``path`` and the key otherwise."""
    if key not in cam:
        raise SourceError(f"{path}: camera.{key} is missing (needs w, h, fx, fy, cx, cy)")
    v = cam[key]
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and want == "a positive integer":
        ok = float(v).is_integer()
    if ok and want != "a number":
        ok = v > 0
    if not ok:
        raise SourceError(f"{path}: camera.{key} must be {want}, got {v!r}")
    return float(v)


def read_cam_params(path: str | Path) -> tuple[Camera, float]:
    """The camera (pixels) and depth scale (units per metre; DEPTH_SCALE when "scale" is absent) of
    a cam_params.json. SourceError naming the file and the key when one is missing or bad."""
    path = Path(path)
    data = _read_json(path)
    cam = data.get("camera") if isinstance(data, dict) else None
    if not isinstance(cam, dict):
        raise SourceError(f'{path}: expected {{"camera": {{"w", "h", "fx", "fy", "cx", "cy"}}}}')
    w, h = (int(_number(cam, k, path, "a positive integer")) for k in ("w", "h"))
    fx, fy = (_number(cam, k, path, "a positive number") for k in ("fx", "fy"))
    cx, cy = (_number(cam, k, path, "a number") for k in ("cx", "cy"))
    scale = _number(cam, "scale", path, "a positive number") if "scale" in cam else DEPTH_SCALE
    return Camera(fx, fy, cx, cy, w, h), scale


# -- traj.txt -------------------------------------------------------------------------------------


def format_pose_line(T: np.ndarray) -> str:
    """One traj.txt line: the 16 numbers of a 4x4, row-major, exact (shortest round-trip repr)."""
    return " ".join(repr(float(v)) for v in np.asarray(T, dtype=np.float64).reshape(16))


def write_traj(path: str | Path, poses: Iterable[np.ndarray]) -> Path:
    """One :func:`format_pose_line` per [4,4] pose."""
    return atomic_write_text(path, "".join(format_pose_line(T) + "\n" for T in poses))


class TrajLine(NamedTuple):
    """One non-blank line of a traj.txt."""

    where: str
    """'<file> line L (frame N)', for messages."""
    pose: np.ndarray | None
    """[4,4] float64 exactly as written; None when the line is malformed."""
    error: str
    """Why the line is malformed (names ``where``); '' when ``pose`` is set."""


def read_traj_lines(path: str | Path) -> list[TrajLine]:
    """Every non-blank line of a traj.txt, frame k = k-th such line; a malformed line is kept with
    its error so that a source can skip that frame. SourceError when the file is missing."""
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"trajectory not found: {path}")
    out: list[TrajLine] = []
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines()):
        if not line.strip():
            continue
        where = f"{path} line {k + 1} (frame {len(out)})"
        try:
            vals = np.array(line.split(), dtype=np.float64)
        except ValueError:
            out.append(TrajLine(where, None, f"{where}: cannot parse numbers"))
            continue
        if vals.size != 16:
            out.append(TrajLine(where, None, f"{where}: expected 16 numbers, got {vals.size}"))
            continue
        out.append(TrajLine(where, vals.reshape(4, 4), ""))
    return out


def read_traj(path: str | Path) -> np.ndarray:
    """[N,4,4] float64 poses of a traj.txt exactly as written; SourceError at the first bad
    line."""
    poses = []
    for line in read_traj_lines(path):
        if line.pose is None:
            raise SourceError(line.error)
        poses.append(line.pose)
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


# -- objects.json ---------------------------------------------------------------------------------


def _read_json(path: Path):
    if not path.is_file():
        raise SourceError(f"{path}: file not found")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: not valid JSON: {exc}") from None


def objects_to_json(objects: Iterable[SceneObject]) -> str:
    body = {
        str(o.id): {
            "label": o.label,
            "category": o.category,
            "parent": o.parent,
            "center": [float(v) for v in o.center],
            "bbox_min": [float(v) for v in o.bbox_min],
            "bbox_max": [float(v) for v in o.bbox_max],
        }
        for o in sorted(objects, key=lambda o: o.id)
    }
    return json.dumps(body, indent=1)


def write_objects_json(path: str | Path, objects: Iterable[SceneObject]) -> Path:
    return atomic_write_text(path, objects_to_json(objects))


def read_objects_json(path: str | Path) -> list[SceneObject]:
    """Objects of an ``instances/objects.json`` in id order; SourceError naming the file and the
    id when one is malformed."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, dict):
        raise SourceError(f"{path}: expected an object keyed by id, got {type(data).__name__}")
    out = []
    for key, v in data.items():
        try:
            parent = v.get("parent")
            out.append(
                SceneObject(
                    int(key),
                    str(v["label"]),
                    str(v["category"]),
                    None if parent is None else int(parent),
                    v["center"],
                    v["bbox_min"],
                    v["bbox_max"],
                )
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise SourceError(
                f"{path}: object '{key}' is malformed: {type(exc).__name__}: {exc}"
            ) from None
    return sorted(out, key=lambda o: o.id)


# -- gt/changes.json ------------------------------------------------------------------------------


def _xyz(v: np.ndarray | None):
    return None if v is None else [float(x) for x in v]


def write_changes_json(path: str | Path, changes: Iterable[SceneChange]) -> Path:
    body = [
        {
            "type": c.type,
            "object_id": int(c.object_id),
            "label": c.label,
            "before_center": _xyz(c.before_center),
            "after_center": _xyz(c.after_center),
        }
        for c in changes
    ]
    return atomic_write_text(path, json.dumps(body, indent=1))


def read_changes_json(path: str | Path) -> list[SceneChange]:
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, list):
        raise SourceError(f"{path}: expected a list of changes, got {type(data).__name__}")
    out = []
    for i, v in enumerate(data):
        try:
            out.append(
                SceneChange(
                    v["type"],
                    int(v["object_id"]),
                    str(v["label"]),
                    v.get("before_center"),
                    v.get("after_center"),
                )
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise SourceError(
                f"{path}: change #{i} is malformed: {type(exc).__name__}: {exc}"
            ) from None
    return out


# -- gt/semantic_points.npz -----------------------------------------------------------------------


def write_semantic_points(path: str | Path, sp: SemanticPoints) -> Path:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                points=sp.points,
                object_ids=sp.object_ids,
                labels=sp.labels,
                class_names=np.array(sp.class_names),
            )

    return atomic_write_with(path, write)


def read_semantic_points(path: str | Path) -> SemanticPoints:
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            return SemanticPoints(z["points"], z["object_ids"], z["labels"], list(z["class_names"]))
    except (KeyError, ValueError, OSError) as exc:
        raise SourceError(f"{path}: not a semantic point file: {exc}") from None


# -- queries.jsonl --------------------------------------------------------------------------------


def write_queries_jsonl(path: str | Path, queries: Iterable[RetrievalQuery]) -> Path:
    lines = [
        json.dumps({"query": q.query, "type": q.type, "kind": q.kind,
                    "targets": [int(t) for t in q.targets]})  # fmt: skip
        for q in queries
    ]
    return atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))


# -- the whole folder -----------------------------------------------------------------------------


def read_ground_truth(seq_dir: str | Path) -> SceneGroundTruth:
    """The ground truth of a sequence folder: its objects, and its semantic points and changes
    when present."""
    seq_dir = Path(seq_dir)
    objects = read_objects_json(seq_dir / OBJECTS)
    sp_path = seq_dir / SEMANTIC_POINTS
    ch_path = seq_dir / CHANGES
    return SceneGroundTruth(
        objects,
        support_from_parents(objects),
        read_semantic_points(sp_path) if sp_path.is_file() else None,
        read_changes_json(ch_path) if ch_path.is_file() else [],
    )


@dataclass
class WrittenSequence:
    """What :func:`write_replica_sequence` wrote."""

    path: Path
    frames: int
    objects: int
    changes: int
    queries: int
    semantic_points: int


def _png16(path: Path, img: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), img):
        raise SourceError(f"{path}: cv2 could not write the image")


def write_replica_sequence(
    out_dir: str | Path,
    frames: Iterable[Frame],
    gt: SceneGroundTruth | None = None,
    jpeg_quality: int = JPEG_QUALITY,
) -> WrittenSequence:
    """Write ``frames`` (and ``gt``) in the layout, atomically (the whole folder appears at once).
    traj.txt holds each frame's true pose (``gt_pose``, else ``pose``); when the streamed poses
    differ from the true ones (odometry), they go to traj_odometry.txt."""
    import cv2

    out_dir = Path(out_dir)
    counts = {"frames": 0, "queries": 0}
    # 4:4:4 chroma: with the default 4:2:0 subsampling the files alone would cap PSNR at ~34 dB
    jpeg_params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    if hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):
        jpeg_params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]

    def build(tmp: Path) -> None:
        (tmp / RESULTS).mkdir(parents=True)
        traj, odo = [], []
        camera = None
        with_instances = False
        for i, fr in enumerate(frames):
            camera = camera or fr.camera
            true_pose = fr.gt_pose if fr.gt_pose is not None else fr.pose
            if true_pose is None:
                raise SourceError(f"frame {fr.index}: no pose to write into {TRAJ}")
            traj.append(true_pose)
            odo.append(fr.pose if fr.pose is not None else true_pose)
            bgr = np.ascontiguousarray(fr.rgb[:, :, ::-1])
            if not cv2.imwrite(str(color_path(tmp, i)), bgr, jpeg_params):
                raise SourceError(f"{out_dir}: could not write frame {i}")
            _png16(depth_path(tmp, i), depth_to_png16(fr.depth))
            if fr.instance_ids is not None:
                if not with_instances:
                    (tmp / INSTANCES).mkdir()
                    with_instances = True
                ids = fr.instance_ids
                if ids.min() < 0 or ids.max() > 65535:
                    raise ShapeError(f"frame {fr.index}: instance ids must fit uint16")
                _png16(instance_path(tmp, i), ids.astype(np.uint16))
            counts["frames"] += 1
        if camera is None:
            raise SourceError(f"{out_dir}: the source yielded no frames")
        write_traj(tmp / TRAJ, traj)
        if any(not np.array_equal(a, b) for a, b in zip(odo, traj, strict=True)):
            write_traj(tmp / TRAJ_ODOMETRY, odo)
        write_cam_params(tmp / CAM_PARAMS, camera)
        if gt is not None:
            write_objects_json(tmp / OBJECTS, gt.objects)
            if gt.semantic is not None:
                write_semantic_points(tmp / SEMANTIC_POINTS, gt.semantic)
            if gt.changes:
                write_changes_json(tmp / CHANGES, gt.changes)
            queries = make_language_queries(gt)
            write_queries_jsonl(tmp / QUERIES, queries)
            counts["queries"] = len(queries)

    atomic_replace_dir(out_dir, build, kind=SEQUENCE_KIND, what="sequence")
    return WrittenSequence(
        out_dir,
        counts["frames"],
        len(gt.objects) if gt else 0,
        len(gt.changes) if gt else 0,
        counts["queries"],
        len(gt.semantic.points) if gt and gt.semantic is not None else 0,
    )
