"""Ground truth of a scene and the NICE-SLAM Replica layout on disk.

Types: :class:`SceneObject`, :class:`SupportRelation`, :class:`SemanticPoints`,
:class:`SceneChange`, :class:`RetrievalQuery` and :class:`SceneGroundTruth` (what a source with
ground truth, e.g. the synthetic one, returns from ``source.ground_truth()``).

Files (written by :func:`write_replica_sequence`, read by the ``read_*`` functions)::

    DIR/results/frame000000.jpg      RGB, JPEG quality 95, 4:4:4 chroma
    DIR/results/depth000000.png      uint16, metres x 6553.5 (0 = invalid)
    DIR/traj.txt                     one camera-to-world 4x4 per line, row-major, 16 numbers
    DIR/cam_params.json              {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}
    DIR/instances/inst000000.png     uint16 object id per pixel (0 = room)
    DIR/instances/objects.json       {"<id>": {"label", "category", "parent", "center", "bbox_min", "bbox_max"}}
    DIR/gt/semantic_points.npz       points [M,3] f32, object_ids [M] i32, labels [M] i32, class_names [C]
    DIR/gt/changes.json              [{"type", "object_id", "label", "before_center", "after_center"}]
    DIR/queries.jsonl                {"query", "type": "hierarchical"|"simple", "targets": [ids]}
    DIR/traj_odometry.txt            (only with pose noise) the perturbed poses the source streams
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from gsg_core.errors import ShapeError, SourceError
from gsg_core.io.atomic import atomic_replace_dir, atomic_write_text
from gsg_core.types import Camera, Frame

CATEGORIES = ("Asset", "Ordinary", "Standalone")
CHANGE_TYPES = ("disappear", "relocate", "appear")
DEPTH_SCALE = 6553.5
"""Depth PNG units per metre (NICE-SLAM's Replica)."""
JPEG_QUALITY = 95


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ShapeError(f"{what}: expected 3 finite numbers, got {v!r}")
    return a


@dataclass
class SceneObject:
    """One ground-truth object."""

    id: int
    """Object id as in the instance images (>= 1)."""
    label: str
    category: str
    """Asset | Ordinary | Standalone."""
    parent: int | None
    """Id of the asset it stands on (Ordinary objects), else None."""
    center: np.ndarray
    """[3] centre of the 3D box, metres, world."""
    bbox_min: np.ndarray
    """[3] axis-aligned box, world."""
    bbox_max: np.ndarray

    def __post_init__(self) -> None:
        where = f"object {self.id} ('{self.label}')"
        if self.category not in CATEGORIES:
            raise ShapeError(
                f"{where}: category must be one of {CATEGORIES}, got {self.category!r}"
            )
        self.center = _vec3(self.center, f"{where}: center")
        self.bbox_min = _vec3(self.bbox_min, f"{where}: bbox_min")
        self.bbox_max = _vec3(self.bbox_max, f"{where}: bbox_max")


@dataclass(frozen=True)
class SupportRelation:
    """``child`` stands on ``parent`` (the scene graph's ``on`` edge)."""

    child: int
    parent: int
    relation: str = "on"


@dataclass
class SemanticPoints:
    """A labelled surface point cloud for 3D semantic segmentation.

    points [M,3] float32, object_ids [M] int32 (0 = room), labels [M] int32 into class_names
    (class 0 = background).
    """

    points: np.ndarray
    object_ids: np.ndarray
    labels: np.ndarray
    class_names: list[str]

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float32)
        self.object_ids = np.asarray(self.object_ids, dtype=np.int32).reshape(-1)
        self.labels = np.asarray(self.labels, dtype=np.int32).reshape(-1)
        self.class_names = [str(c) for c in self.class_names]
        m = len(self.points)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ShapeError(
                f"semantic points: points must be [M,3], got {list(self.points.shape)}"
            )
        if len(self.object_ids) != m or len(self.labels) != m:
            raise ShapeError(
                f"semantic points: {m} points but {len(self.object_ids)} object ids and "
                f"{len(self.labels)} labels"
            )
        if m and (self.labels.min() < 0 or self.labels.max() >= len(self.class_names)):
            raise ShapeError(
                f"semantic points: labels must index class_names ({len(self.class_names)})"
            )


@dataclass
class SceneChange:
    """One true change between two visits of a scene."""

    type: Literal["disappear", "relocate", "appear"]
    object_id: int
    label: str
    before_center: np.ndarray | None
    """[3] where it was (None for appear)."""
    after_center: np.ndarray | None
    """[3] where it is now (None for disappear)."""

    def __post_init__(self) -> None:
        if self.type not in CHANGE_TYPES:
            raise ShapeError(
                f"change of object {self.object_id}: type must be one of {CHANGE_TYPES}, got {self.type!r}"
            )
        if self.before_center is not None:
            self.before_center = _vec3(
                self.before_center, f"change of object {self.object_id}: before_center"
            )
        if self.after_center is not None:
            self.after_center = _vec3(
                self.after_center, f"change of object {self.object_id}: after_center"
            )


@dataclass
class RetrievalQuery:
    """A language query about the scene with the ids of the objects that answer it."""

    query: str
    type: Literal["hierarchical", "simple"]
    targets: list[int]


@dataclass
class SceneGroundTruth:
    """Everything known about one scene (one visit)."""

    objects: list[SceneObject]
    support: list[SupportRelation] = field(default_factory=list)
    semantic: SemanticPoints | None = None
    changes: list[SceneChange] = field(default_factory=list)

    def by_id(self) -> dict[int, SceneObject]:
        return {o.id: o for o in self.objects}

    def labels(self) -> dict[int, str]:
        return {o.id: o.label for o in self.objects}


def support_from_parents(objects: Iterable[SceneObject]) -> list[SupportRelation]:
    """The support relations implied by the objects' ``parent`` fields."""
    return [SupportRelation(o.id, o.parent) for o in objects if o.parent is not None]


# -- objects.json ---------------------------------------------------------------------------------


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


def _read_json(path: Path):
    if not path.is_file():
        raise SourceError(f"{path}: file not found")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: not valid JSON: {exc}") from None


def read_objects_json(path: str | Path) -> list[SceneObject]:
    """Objects of an ``instances/objects.json``; SourceError naming the file and id when malformed."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, dict):
        raise SourceError(f"{path}: expected an object keyed by id, got {type(data).__name__}")
    out = []
    for key, v in data.items():
        try:
            oid = int(key)
            parent = v.get("parent")
            out.append(
                SceneObject(
                    oid,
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


# -- changes.json ---------------------------------------------------------------------------------


def _c(v: np.ndarray | None):
    return None if v is None else [float(x) for x in v]


def write_changes_json(path: str | Path, changes: Iterable[SceneChange]) -> Path:
    body = [
        {
            "type": c.type,
            "object_id": int(c.object_id),
            "label": c.label,
            "before_center": _c(c.before_center),
            "after_center": _c(c.after_center),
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


# -- semantic_points.npz --------------------------------------------------------------------------


def write_semantic_points(path: str | Path, sp: SemanticPoints) -> Path:
    from gsg_core.io.atomic import atomic_write_with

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

_TEMPLATES = (
    "the {t} on the {a}",
    "a {t} on the {a}",
    "the {t} that is on the {a}",
    "{t} on top of the {a}",
)


def make_queries(gt: SceneGroundTruth) -> list[RetrievalQuery]:
    """Descriptive retrieval queries about a scene.

    hierarchical: "the <label> on the <parent label>" for every (label, parent label) pair of the
    Ordinary objects; the targets are all objects that match the pair.
    simple: "the <label>" for every label; the targets are all objects with it.
    """
    objs = gt.by_id()
    pairs: dict[tuple[str, str], list[int]] = {}
    for o in gt.objects:
        if o.parent is not None and o.parent in objs:
            pairs.setdefault((o.label, objs[o.parent].label), []).append(o.id)
    out = []
    for k, ((t, a), ids) in enumerate(sorted(pairs.items())):
        out.append(
            RetrievalQuery(
                _TEMPLATES[k % len(_TEMPLATES)].format(t=t, a=a), "hierarchical", sorted(ids)
            )
        )
    by_label: dict[str, list[int]] = {}
    for o in gt.objects:
        by_label.setdefault(o.label, []).append(o.id)
    for label, ids in sorted(by_label.items()):
        out.append(RetrievalQuery(f"the {label}", "simple", sorted(ids)))
    return out


def write_queries_jsonl(path: str | Path, queries: Iterable[RetrievalQuery]) -> Path:
    lines = [
        json.dumps({"query": q.query, "type": q.type, "targets": [int(t) for t in q.targets]})
        for q in queries
    ]
    return atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))


def read_queries_jsonl(path: str | Path) -> list[RetrievalQuery]:
    """Queries of a ``queries.jsonl``; targets may be ids (int) or labels (str)."""
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"{path}: file not found")
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            v = json.loads(line)
            qtype = v.get("type", "simple")
            if qtype not in ("hierarchical", "simple"):
                raise ValueError(f"type must be hierarchical or simple, got {qtype!r}")
            out.append(RetrievalQuery(str(v["query"]), qtype, list(v["targets"])))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as exc:
            raise SourceError(f"{path}:{n}: malformed query: {exc}") from None
    return out


# -- the Replica layout ---------------------------------------------------------------------------


def format_pose_line(T: np.ndarray) -> str:
    """One traj.txt line: the 16 numbers of a 4x4, row-major, exact (shortest round-trip repr)."""
    return " ".join(repr(float(v)) for v in np.asarray(T, dtype=np.float64).reshape(16))


def read_traj(path: str | Path) -> np.ndarray:
    """[N,4,4] poses of a traj.txt."""
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"{path}: file not found")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        vals = line.split()
        if len(vals) != 16:
            raise SourceError(f"{path}:{n}: expected 16 numbers, got {len(vals)}")
        try:
            rows.append(np.array([float(v) for v in vals]).reshape(4, 4))
        except ValueError as exc:
            raise SourceError(f"{path}:{n}: {exc}") from None
    return np.stack(rows) if rows else np.zeros((0, 4, 4))


def cam_params(camera: Camera, scale: float = DEPTH_SCALE) -> dict:
    return {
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


def depth_to_png16(depth: np.ndarray, scale: float = DEPTH_SCALE) -> np.ndarray:
    """[H,W] metres -> uint16 units (rounded; beyond 65535 units and invalid -> 0)."""
    d = np.asarray(depth, dtype=np.float64)
    v = np.round(d * scale)
    v = np.where(np.isfinite(v) & (v > 0) & (v <= 65535), v, 0)
    return v.astype(np.uint16)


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
    """Write ``frames`` (and ``gt``) in the NICE-SLAM Replica layout, atomically (the whole folder
    appears at once). traj.txt holds each frame's true pose (``gt_pose``, else ``pose``); when the
    streamed poses differ from the true ones (odometry), they go to traj_odometry.txt."""
    import cv2

    out_dir = Path(out_dir)
    counts = {"frames": 0, "queries": 0}
    # 4:4:4 chroma: with the default 4:2:0 subsampling the files alone would cap PSNR at ~34 dB
    jpeg_params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    if hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):
        jpeg_params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]

    def build(tmp: Path) -> None:
        (tmp / "results").mkdir(parents=True)
        traj, odo = [], []
        camera = None
        with_instances = False
        for i, fr in enumerate(frames):
            camera = camera or fr.camera
            true_pose = fr.gt_pose if fr.gt_pose is not None else fr.pose
            if true_pose is None:
                raise SourceError(f"frame {fr.index}: no pose to write into traj.txt")
            traj.append(format_pose_line(true_pose))
            odo.append(format_pose_line(fr.pose if fr.pose is not None else true_pose))
            bgr = np.ascontiguousarray(fr.rgb[:, :, ::-1])
            if not cv2.imwrite(str(tmp / "results" / f"frame{i:06d}.jpg"), bgr, jpeg_params):
                raise SourceError(f"{out_dir}: could not write frame {i}")
            _png16(tmp / "results" / f"depth{i:06d}.png", depth_to_png16(fr.depth))
            if fr.instance_ids is not None:
                if not with_instances:
                    (tmp / "instances").mkdir()
                    with_instances = True
                ids = fr.instance_ids
                if ids.min() < 0 or ids.max() > 65535:
                    raise ShapeError(f"frame {fr.index}: instance ids must fit uint16")
                _png16(tmp / "instances" / f"inst{i:06d}.png", ids.astype(np.uint16))
            counts["frames"] += 1
        if camera is None:
            raise SourceError(f"{out_dir}: the source yielded no frames")
        (tmp / "traj.txt").write_text("\n".join(traj) + "\n")
        if odo != traj:
            (tmp / "traj_odometry.txt").write_text("\n".join(odo) + "\n")
        (tmp / "cam_params.json").write_text(json.dumps(cam_params(camera), indent=1))
        if gt is not None:
            (tmp / "instances").mkdir(exist_ok=True)
            (tmp / "instances" / "objects.json").write_text(objects_to_json(gt.objects))
            (tmp / "gt").mkdir()
            if gt.semantic is not None:
                write_semantic_points(tmp / "gt" / "semantic_points.npz", gt.semantic)
            if gt.changes:
                write_changes_json(tmp / "gt" / "changes.json", gt.changes)
            queries = make_queries(gt)
            write_queries_jsonl(tmp / "queries.jsonl", queries)
            counts["queries"] = len(queries)

    atomic_replace_dir(out_dir, build)
    return WrittenSequence(
        out_dir,
        counts["frames"],
        len(gt.objects) if gt else 0,
        len(gt.changes) if gt else 0,
        counts["queries"],
        len(gt.semantic.points) if gt and gt.semantic is not None else 0,
    )


def read_ground_truth(seq_dir: str | Path) -> SceneGroundTruth:
    """The ground truth beside a Replica-layout sequence (objects; semantic points and changes when
    present)."""
    seq_dir = Path(seq_dir)
    objects = read_objects_json(seq_dir / "instances" / "objects.json")
    sp_path = seq_dir / "gt" / "semantic_points.npz"
    ch_path = seq_dir / "gt" / "changes.json"
    return SceneGroundTruth(
        objects,
        support_from_parents(objects),
        read_semantic_points(sp_path) if sp_path.is_file() else None,
        read_changes_json(ch_path) if ch_path.is_file() else [],
    )
