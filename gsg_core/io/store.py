"""Map format v1 on disk (docs/map-format.md): save atomically, load with checks.

    MAP/manifest.json         format name, version, frames seen, source, resolved config, counts
    MAP/gaussians.ply         one vertex per Gaussian (gsg_core.io.ply)
    MAP/objects.json          list of objects in id order
    MAP/object_features.npy   [n_objects, D] float32, same order
    MAP/scene_graph.json      node-link graph, or null when none was built
    MAP/config.yaml           the resolved run config (the manifest holds the same data)
    MAP/keyframes.npz         optional: the mapper's keyframes, so that ``gsg run --resume`` picks
                              up where it stopped (not needed to use the map)
    MAP/trajectory.txt        the pose of each frame the runs tracked (TUM format): the pose a
                              mapped frame was mapped with, with
    MAP/views.json            the camera, source frame, visit and mapped flag of each line, and
    MAP/trajectory_gt.txt     the true poses of the lines that have one (TUM format)

A save builds the whole directory beside MAP and swaps it in (gsg_core.io.atomic.atomic_replace_dir),
so a crash or SIGKILL at any moment leaves the previous complete map (or the new one) in place. It
only replaces a folder that is missing, empty or a gsg map (:func:`map_dir_problem`); reading a
map first repairs a crash between the two renames of a save.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from gsg_core import __version__
from gsg_core.errors import GsgError, MapFormatError, ShapeError
from gsg_core.gaussians import Gaussians, MapObject, ObjectTable, object_extents
from gsg_core.io.atomic import (
    INVENTORY,
    atomic_replace_dir,
    foreign_problem,
    inventory_problem,
    read_marker,
    recover_dir,
)
from gsg_core.io.ply import read_ply, write_ply
from gsg_core.mapping.keyframes import Keyframe, keyframes_to_arrays, read_keyframes
from gsg_core.types import Camera, Frame

FORMAT_NAME = "gsg-map"
FORMAT_VERSION = 1

MANIFEST = "manifest.json"
GAUSSIANS = "gaussians.ply"
OBJECTS = "objects.json"
FEATURES = "object_features.npy"
GRAPH = "scene_graph.json"
KEYFRAMES = "keyframes.npz"
CONFIG = "config.yaml"
TRAJECTORY = "trajectory.txt"
TRAJECTORY_GT = "trajectory_gt.txt"
VIEWS = "views.json"
TRAJECTORY_FILES = (TRAJECTORY, VIEWS, TRAJECTORY_GT)
REQUIRED_FILES = (MANIFEST, GAUSSIANS, OBJECTS, FEATURES, GRAPH)
UNLISTED_MAP_FILES = frozenset({*REQUIRED_FILES, KEYFRAMES, CONFIG, "changes.jsonl",
                                *TRAJECTORY_FILES})  # fmt: skip
"""The files a map folder without an inventory (gsg_core.io.atomic.INVENTORY) may hold and still
be recognised as a gsg map by its manifest alone."""


@dataclass
class MapManifest:
    """Contents of manifest.json."""

    frames_seen: int
    """Frames of the source consumed so far (mapped or held out); resume starts after them."""
    n_gaussians: int
    """Vertices in gaussians.ply."""
    n_objects: int
    """Entries in objects.json and rows of object_features.npy."""
    feature_dim: int
    """Columns of object_features.npy."""
    next_object_id: int
    """The id the next new object gets (ids are never reused)."""
    source: dict[str, Any] = field(default_factory=dict)
    """The source section of the config (type and options) the map was built from."""
    config: dict[str, Any] = field(default_factory=dict)
    """The whole resolved run config as plain data."""
    stats: dict[str, Any] = field(default_factory=dict)
    """Run statistics (seconds per frame, frames mapped, ...), informational."""
    format: str = FORMAT_NAME
    version: int = FORMAT_VERSION
    gsg_version: str = __version__
    created: str = ""
    """UTC time of the save, ISO 8601."""

    def to_json(self) -> dict[str, Any]:
        return {
            "format": self.format, "version": self.version, "gsg_version": self.gsg_version,
            "created": self.created, "frames_seen": self.frames_seen,
            "n_gaussians": self.n_gaussians, "n_objects": self.n_objects,
            "feature_dim": self.feature_dim, "next_object_id": self.next_object_id,
            "source": self.source, "config": self.config, "stats": self.stats,
        }  # fmt: skip


@dataclass
class SavedMap:
    """A map as loaded from disk."""

    gaussians: Gaussians
    objects: ObjectTable
    graph: dict | None
    """The scene graph in networkx node-link form, or None."""
    manifest: MapManifest
    keyframes: list[Keyframe] = field(default_factory=list)
    """Only filled by ``load_map(..., keyframes=True)``."""
    path: Path | None = None
    trajectory: MapTrajectory | None = None
    """The poses the map's frames were mapped with (trajectory.txt), None for a map without."""


def _finite_list(a: np.ndarray) -> list[float] | None:
    vals = [float(x) for x in np.asarray(a).reshape(-1)]
    return None if any(not math.isfinite(v) for v in vals) else vals


def object_records(gaussians: Gaussians, objects: ObjectTable) -> list[dict[str, Any]]:
    """objects.json entries, in id order (centre and box from the object's Gaussians)."""
    recs = []
    for oid in objects.ids():
        o = objects[oid]
        center, lo, hi, n = object_extents(gaussians, oid)
        recs.append({
            "id": int(oid), "label": o.label, "name": o.name,
            "labels": {str(k): int(v) for k, v in o.label_counts.items()},
            "category": o.category, "n_obs": int(o.n_obs), "n_gaussians": int(n),
            "center": _finite_list(center), "bbox_min": _finite_list(lo), "bbox_max": _finite_list(hi),
        })  # fmt: skip
    return recs


def save_map(
    path: str | Path,
    gaussians: Gaussians,
    objects: ObjectTable,
    *,
    frames_seen: int,
    graph: dict | None = None,
    config: dict[str, Any] | None = None,
    keyframes: list[Keyframe] | None = None,
    stats: dict[str, Any] | None = None,
    extra_files: dict[str, str] | None = None,
) -> Path:
    """Write map format v1 at ``path`` atomically (replacing an existing map there).

    ``config`` is the resolved run config as plain data (``config_to_dict``); its ``source``
    section is copied into the manifest. ``extra_files`` (file name -> text, e.g.
    ``changes.jsonl``) go into the same directory swap, so they are never out of step with the
    map. Returns ``path``; a symlink ``path`` is followed (the map it points to is replaced).

    ``path`` must be missing, an empty folder or a gsg map (:func:`map_dir_problem`), else
    ConfigError names it and why, and nothing is written. When writing fails (disk full, any
    OSError), :class:`gsg_core.io.atomic.OutputWriteError` names ``path`` and says the previous
    map is kept, and it is: the half-written copy is removed.
    """
    path = Path(path)
    reserved = {GAUSSIANS, OBJECTS, FEATURES, GRAPH, CONFIG, KEYFRAMES, MANIFEST}
    for name in extra_files or {}:
        if name in reserved or Path(name).name != name or name.startswith("."):
            raise ValueError(f"save_map: extra file name {name!r} is not allowed")
    config = config or {}
    recs = object_records(gaussians, objects)
    feats = objects.feature_matrix()
    if feats.ndim != 2 or feats.shape[0] != len(recs):
        raise ShapeError(f"object features {feats.shape} do not match {len(recs)} objects")
    manifest = MapManifest(
        frames_seen=int(frames_seen),
        n_gaussians=len(gaussians),
        n_objects=len(recs),
        feature_dim=int(feats.shape[1]),
        next_object_id=int(objects.next_id),
        source=dict(config.get("source") or {}),
        config=config,
        stats=stats or {},
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
    )

    def build(tmp: Path) -> None:
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; a map is an ordinary output folder
        write_ply(tmp / GAUSSIANS, gaussians)
        (tmp / OBJECTS).write_text(json.dumps(recs, indent=1), encoding="utf-8")
        with open(tmp / FEATURES, "wb") as f:
            np.save(f, feats.astype(np.float32), allow_pickle=False)
        (tmp / GRAPH).write_text(json.dumps(graph, default=_json_default), encoding="utf-8")
        if config:  # for people; the same body as gsg_core.config.write_resolved
            (tmp / CONFIG).write_text(yaml.safe_dump(config, sort_keys=False), encoding="utf-8")
        if keyframes:
            with open(tmp / KEYFRAMES, "wb") as f:
                np.savez_compressed(f, **keyframes_to_arrays(keyframes))
        for name, text in (extra_files or {}).items():
            (tmp / name).write_text(text, encoding="utf-8")
        # the manifest last: a directory with a manifest is complete
        (tmp / MANIFEST).write_text(json.dumps(manifest.to_json(), indent=2, default=_json_default),
                                    encoding="utf-8")  # fmt: skip

    return atomic_replace_dir(path, build, kind=FORMAT_NAME, vet=map_dir_problem, what="map")


def map_dir_problem(path: str | Path) -> str | None:
    """None when the existing folder ``path`` is a gsg map that a save may replace, else why not.

    A map is recognised by its inventory (gsg_core.io.atomic.INVENTORY, kind ``gsg-map``, and
    nothing under it that the inventory does not list) or, lacking one, by a manifest.json whose
    ``format`` is ``gsg-map`` in a folder holding only files named in UNLISTED_MAP_FILES.
    """
    path = Path(path)
    why = inventory_problem(path, FORMAT_NAME)
    if why is None or (path / INVENTORY).exists():
        return why
    m, why = read_marker(path, MANIFEST)
    if m is None:
        return why
    if m.get("format") != FORMAT_NAME:
        return f"its {MANIFEST} does not say format {FORMAT_NAME!r}"
    return foreign_problem([p.name for p in path.iterdir() if p.name not in UNLISTED_MAP_FILES
                            or not p.is_file() or p.is_symlink()])  # fmt: skip


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# ---------------------------------------------------------------------------------------------
# loading


def _read_json(p: Path) -> Any:
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise MapFormatError(f"{p}: cannot read: {exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapFormatError(f"{p}: not valid JSON: {exc}") from None


def read_manifest(path: str | Path) -> MapManifest:
    """Read and check MAP/manifest.json (format name, version, field types).

    A crash between the two renames of a save is repaired first (gsg_core.io.atomic.recover_dir),
    so a map is readable right after any crash."""
    path = Path(path)
    recover_dir(path)
    p = path / MANIFEST
    if not path.is_dir():
        raise MapFormatError(f"{path}: no map here (not a directory)")
    if not p.is_file():
        raise MapFormatError(f"{path}: not a gsg map: {MANIFEST} is missing")
    m = _read_json(p)
    if not isinstance(m, dict):
        raise MapFormatError(f"{p}: expected a JSON object, got {type(m).__name__}")
    if m.get("format") != FORMAT_NAME:
        raise MapFormatError(f"{p}: format is {m.get('format')!r}, expected {FORMAT_NAME!r}")
    version = m.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise MapFormatError(f"{p}: 'version' must be the integer {FORMAT_VERSION}, "
                             f"got {type(version).__name__} {version!r}")  # fmt: skip
    if version != FORMAT_VERSION:
        newer = isinstance(version, int) and version > FORMAT_VERSION
        hint = " (written by a newer gsg; upgrade gsg)" if newer else ""
        raise MapFormatError(f"{p}: map format version {version!r}, this gsg reads version "
                             f"{FORMAT_VERSION}{hint}")  # fmt: skip
    ints = ("frames_seen", "n_gaussians", "n_objects", "feature_dim", "next_object_id")
    for k in ints:
        v = m.get(k)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise MapFormatError(f"{p}: '{k}' must be a non-negative integer, got {v!r}")
    for k in ("source", "config", "stats"):
        if not isinstance(m.get(k, {}), dict):
            raise MapFormatError(f"{p}: '{k}' must be an object")
    return MapManifest(
        **{k: m[k] for k in ints},
        source=m.get("source", {}), config=m.get("config", {}), stats=m.get("stats", {}),
        format=m["format"], version=version, gsg_version=str(m.get("gsg_version", "")),
        created=str(m.get("created", "")),
    )  # fmt: skip


def _parse_objects(p: Path, recs: Any, feats: np.ndarray, manifest: MapManifest) -> ObjectTable:
    if not isinstance(recs, list):
        raise MapFormatError(f"{p}: expected a JSON list of objects, got {type(recs).__name__}")
    if len(recs) != manifest.n_objects:
        raise MapFormatError(f"{p}: {len(recs)} objects, manifest says {manifest.n_objects}")
    table = ObjectTable(next_id=manifest.next_object_id, feature_dim=manifest.feature_dim)
    for i, r in enumerate(recs):
        where = f"{p}: object #{i}"
        if not isinstance(r, dict):
            raise MapFormatError(f"{where}: expected an object, got {type(r).__name__}")
        for k in ("id", "label", "labels", "n_obs"):
            if k not in r:
                raise MapFormatError(f"{where}: key '{k}' is missing")
        oid = r["id"]
        if not isinstance(oid, int) or isinstance(oid, bool) or oid < 1:
            raise MapFormatError(f"{where}: id must be an integer >= 1, got {oid!r}")
        if oid in table:
            raise MapFormatError(f"{where}: duplicate id {oid}")
        if oid >= manifest.next_object_id:
            raise MapFormatError(f"{where}: id {oid} >= next_object_id {manifest.next_object_id}")
        labels = r["labels"]
        if not isinstance(labels, dict) or not all(isinstance(v, int) for v in labels.values()):
            raise MapFormatError(f"{where}: 'labels' must map label -> count")
        n_obs = r["n_obs"]
        if not isinstance(n_obs, int) or isinstance(n_obs, bool) or n_obs < 0:
            raise MapFormatError(f"{where}: 'n_obs' must be a non-negative integer, got {n_obs!r}")
        for k in ("category", "name"):
            if not isinstance(r.get(k), (str, type(None))):
                raise MapFormatError(f"{where}: '{k}' must be a string or null, got {r[k]!r}")
        table.objects[oid] = MapObject(
            id=oid, feature=feats[i].copy(), n_obs=n_obs, label_counts=Counter(labels),
            category=r.get("category"), name=r.get("name"),
        )  # fmt: skip
    return table


def load_map(path: str | Path, *, keyframes: bool = False) -> SavedMap:
    """Load map format v1, checking version, files and shapes; MapFormatError names what is wrong.

    A crash between the two renames of a save is repaired first (gsg_core.io.atomic.recover_dir).
    ``keyframes=True`` also reads keyframes.npz when present (for resuming a run).
    """
    path = Path(path)
    recover_dir(path)
    manifest = read_manifest(path)
    for name in REQUIRED_FILES:
        if not (path / name).is_file():
            raise MapFormatError(f"{path}: {name} is missing")
    gaussians = read_ply(path / GAUSSIANS)
    if len(gaussians) != manifest.n_gaussians:
        raise MapFormatError(f"{path / GAUSSIANS}: {len(gaussians)} vertices, "
                             f"manifest says {manifest.n_gaussians}")  # fmt: skip
    try:
        feats = np.load(path / FEATURES, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise MapFormatError(f"{path / FEATURES}: cannot read: {exc}") from None
    want = (manifest.n_objects, manifest.feature_dim)
    if feats.ndim != 2 or feats.shape != want:
        raise MapFormatError(f"{path / FEATURES}: shape {list(feats.shape)}, expected {list(want)} "
                             "(n_objects, feature_dim from the manifest)")  # fmt: skip
    if feats.dtype.kind != "f" or not np.all(np.isfinite(feats)):
        raise MapFormatError(f"{path / FEATURES}: must be finite floats, got {feats.dtype}")
    objects = _parse_objects(path / OBJECTS, _read_json(path / OBJECTS),
                             feats.astype(np.float32), manifest)  # fmt: skip
    used = set(np.unique(gaussians.object_ids.numpy()).tolist()) - {0}
    unknown = sorted(used - set(objects.ids()))
    if unknown:
        raise MapFormatError(f"{path / GAUSSIANS}: object ids {unknown[:5]} are not in {OBJECTS}")
    graph = _read_json(path / GRAPH)
    if graph is not None and not (isinstance(graph, dict) and isinstance(graph.get("nodes"), list)):
        raise MapFormatError(f"{path / GRAPH}: expected null or a node-link graph with 'nodes'")
    kfs: list[Keyframe] = []
    if keyframes and (path / KEYFRAMES).is_file():
        kfs = read_keyframes(path / KEYFRAMES)
    return SavedMap(gaussians, objects, graph, manifest, kfs, path, read_trajectory(path))



# ---------------------------------------------------------------------------------------------
# the trajectory: trajectory.txt, views.json, trajectory_gt.txt


@dataclass
class MappedView:
    """What a map keeps of a frame it mapped, besides the pose it mapped it with."""

    frame: int
    """Index of the frame in its source."""
    timestamp: float
    """The source's timestamp of the frame, seconds."""
    camera: Camera
    true_pose: np.ndarray | None = None
    """[4,4] true camera-to-world pose, where the source has one."""
    mapped: bool = True
    """The frame was mapped (False: only tracked, ``mapping.frames: keyframes``)."""

    @classmethod
    def of(cls, frame: Frame, mapped: bool = True) -> MappedView:
        return cls(int(frame.index), float(frame.timestamp), frame.camera, frame.gt_pose, mapped)


@dataclass
class MapTrajectory:
    """The poses of a map's frames, one row per tracked frame in order: the pose a mapped frame
    was mapped with, the tracked pose of a frame that was only tracked (``mapped`` False).

    A *visit* is one recording: ``gsg run`` and its resumes add rows to the last visit, each
    ``gsg update`` starts a new one (its frames are numbered from 0 again in its own source)."""

    timestamps: np.ndarray
    """[N] float64 source timestamps, seconds."""
    poses: np.ndarray
    """[N,4,4] float64 camera-to-world poses the frames were mapped with (tracked, or the
    source's)."""
    frames: np.ndarray
    """[N] int64 index of each frame in its visit's source."""
    visits: np.ndarray
    """[N] int64 visit of each row, 0 for the first, non-decreasing."""
    camera_ids: np.ndarray
    """[N] int64 row of ``cameras`` each frame was taken with."""
    cameras: list[Camera]
    """The distinct cameras of the rows."""
    true_poses: np.ndarray
    """[N,4,4] float64 true poses, NaN in the rows whose source had none."""
    mapped: np.ndarray | None = None
    """[N] bool: the rows whose frame was mapped (None: all of them)."""

    def __post_init__(self) -> None:
        if self.mapped is None:
            self.mapped = np.ones(len(self.timestamps), dtype=bool)

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def has_true(self) -> np.ndarray:
        """[N] bool: the rows with a true pose."""
        return ~np.isnan(self.true_poses[:, 0, 0])

    @property
    def last_visit(self) -> int:
        """The visit of the last row (-1 when there are none)."""
        return int(self.visits[-1]) if len(self) else -1

    def camera(self, row: int) -> Camera:
        return self.cameras[int(self.camera_ids[row])]

    def rows(self, visit: int | None = None) -> np.ndarray:
        """Row numbers of ``visit`` (all rows when None)."""
        return np.arange(len(self)) if visit is None else np.flatnonzero(self.visits == visit)

    def row_of_frame(self, frame: int, visit: int | None = None) -> int | None:
        """The row of source frame ``frame`` in ``visit`` (default: the last visit), or None."""
        v = self.last_visit if visit is None else visit
        hit = np.flatnonzero((self.visits == v) & (self.frames == frame))
        return int(hit[-1]) if len(hit) else None


def extend_trajectory(base: MapTrajectory | None, views: list[MappedView],
                      poses: list[np.ndarray], *, new_visit: bool) -> MapTrajectory | None:  # fmt: skip
    """``base`` (the trajectory of the map a run started from, or None) followed by the run's own
    mapped frames: ``views[i]`` was mapped with ``poses[i]``. ``new_visit``: they are a new
    recording (``gsg update``), else they continue the last visit (``gsg run``, ``--resume``).
    None when there is nothing to store."""
    if len(views) != len(poses):
        raise ShapeError(f"extend_trajectory: {len(views)} views but {len(poses)} poses")
    if base is None and not views:
        return None
    if base is None:
        z = np.zeros((0, 4, 4))
        base = MapTrajectory(np.zeros(0), z, np.zeros(0, np.int64), np.zeros(0, np.int64),
                             np.zeros(0, np.int64), [], z)  # fmt: skip
    if not views:
        return base
    visit = base.last_visit + 1 if new_visit else max(base.last_visit, 0)
    cameras = list(base.cameras)
    ids = []
    for v in views:
        if v.camera not in cameras:
            cameras.append(v.camera)
        ids.append(cameras.index(v.camera))
    nan = np.full((4, 4), np.nan)
    true = [nan if v.true_pose is None else np.asarray(v.true_pose, np.float64) for v in views]
    return MapTrajectory(
        timestamps=np.concatenate([base.timestamps, [v.timestamp for v in views]]),
        poses=np.concatenate([base.poses, np.asarray(poses, np.float64).reshape(-1, 4, 4)]),
        frames=np.concatenate([base.frames, [v.frame for v in views]]).astype(np.int64),
        visits=np.concatenate([base.visits, np.full(len(views), visit)]).astype(np.int64),
        camera_ids=np.concatenate([base.camera_ids, ids]).astype(np.int64), cameras=cameras,
        true_poses=np.concatenate([base.true_poses, np.stack(true)]),
        mapped=np.concatenate([base.mapped, [v.mapped for v in views]]).astype(bool),
    )  # fmt: skip


TUM_HEADER = "# timestamp tx ty tz qx qy qz qw"


def tum_text(timestamps: np.ndarray, poses: np.ndarray) -> str:
    """TUM trajectory text: a header comment, then ``timestamp tx ty tz qx qy qz qw`` per pose
    (camera-to-world; one space between fields, as evo and the TUM tools read it)."""
    from gsg_core.geometry import rotmat_to_quat_np

    lines = [TUM_HEADER]
    for t, T in zip(timestamps, poses, strict=True):
        w, x, y, z = rotmat_to_quat_np(T[:3, :3])
        vals = " ".join(f"{v:.9f}" for v in (*T[:3, 3], x, y, z, w))
        lines.append(f"{float(t)!r} {vals}")
    return "\n".join(lines) + "\n"


def read_tum_file(path: str | Path, error: type[Exception] = MapFormatError
                  ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """[N] timestamps and [N,4,4] camera-to-world poses of a TUM trajectory file (``timestamp tx
    ty tz qx qy qz qw`` per line; ``#`` comments and blank lines skipped). Any problem raises
    ``error`` naming the file and line."""
    from gsg_core.io.frames import pose_from_tum

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read a TUM trajectory: {exc}") from None
    stamps, poses = [], []
    for k, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        where = f"{path} line {k}"
        if len(parts) != 8:
            raise error(f"{where}: expected 8 numbers (timestamp tx ty tz qx qy qz qw), "
                        f"got {len(parts)}")  # fmt: skip
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise error(f"{where}: not a number in {s!r}") from None
        if not math.isfinite(vals[0]):
            raise error(f"{where}: the timestamp is not finite")
        try:
            poses.append(pose_from_tum(vals[1:], where))
        except GsgError as exc:
            raise error(str(exc)) from None
        stamps.append(vals[0])
    return np.array(stamps, dtype=np.float64), np.array(poses, dtype=np.float64).reshape(-1, 4, 4)


def trajectory_files(traj: MapTrajectory | None) -> dict[str, str]:
    """``{name: text}`` of trajectory.txt, views.json and (when some rows have a true pose)
    trajectory_gt.txt, for ``save_map(extra_files=...)``; empty for None."""
    if traj is None:
        return {}
    cams = [{"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width,
             "height": c.height} for c in traj.cameras]  # fmt: skip
    has = traj.has_true
    views = {"cameras": cams, "frame": traj.frames.tolist(), "visit": traj.visits.tolist(),
             "camera": traj.camera_ids.tolist(), "true_pose": has.tolist(),
             "mapped": traj.mapped.tolist()}  # fmt: skip
    body = ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in views.items())
    out = {TRAJECTORY: tum_text(traj.timestamps, traj.poses), VIEWS: "{\n" + body + "\n}\n"}
    if has.any():
        out[TRAJECTORY_GT] = tum_text(traj.timestamps[has], traj.true_poses[has])
    return out


def _int_list(p: Path, views: dict, key: str, n: int, low: int = 0) -> np.ndarray:
    v = views.get(key)
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, int) and not isinstance(x, bool) and x >= low for x in v)):  # fmt: skip
        raise MapFormatError(f"{p}: '{key}' must be a list of {n} integers >= {low} (one per line "
                             f"of {TRAJECTORY})")  # fmt: skip
    return np.array(v, dtype=np.int64).reshape(n)


def _read_views(p: Path, n: int) -> tuple[dict, list[Camera]]:
    views = _read_json(p)
    if not isinstance(views, dict):
        raise MapFormatError(f"{p}: expected a JSON object, got {type(views).__name__}")
    cams_raw = views.get("cameras")
    if not isinstance(cams_raw, list):
        raise MapFormatError(f"{p}: 'cameras' must be a list of cameras")
    cameras = []
    for i, c in enumerate(cams_raw):
        keys = ("fx", "fy", "cx", "cy", "width", "height")
        if not isinstance(c, dict) or any(k not in c for k in keys):
            raise MapFormatError(f"{p}: camera #{i} must have {', '.join(keys)}")
        if not all(isinstance(c[k], int) and not isinstance(c[k], bool) for k in keys[4:]) or not \
                all(isinstance(c[k], (int, float)) and not isinstance(c[k], bool) for k in keys[:4]):
            raise MapFormatError(f"{p}: camera #{i}: fx fy cx cy must be numbers and width height "
                                 "integers")  # fmt: skip
        try:
            cameras.append(Camera(*(float(c[k]) for k in keys[:4]), c["width"], c["height"]))
        except ShapeError as exc:
            raise MapFormatError(f"{p}: camera #{i}: {exc}") from None
    for key in ("true_pose", "mapped"):
        flags = views.get(key, [True] * n if key == "mapped" else None)  # (mapped: optional)
        if not isinstance(flags, list) or len(flags) != n or not all(isinstance(f, bool)
                                                                     for f in flags):  # fmt: skip
            raise MapFormatError(f"{p}: '{key}' must be a list of {n} booleans (one per line of "
                                 f"{TRAJECTORY})")  # fmt: skip
    return views, cameras


def read_trajectory(path: str | Path) -> MapTrajectory | None:
    """The trajectory stored in map ``path`` (trajectory.txt, views.json, trajectory_gt.txt), or
    None for a map without trajectory.txt. Files that do not fit together are a MapFormatError
    naming the file."""
    path = Path(path)
    tp, vp, gp = (path / n for n in TRAJECTORY_FILES)
    if not tp.is_file():
        if vp.is_file():
            raise MapFormatError(f"{path}: {VIEWS} is there but {TRAJECTORY} is missing")
        return None
    stamps, poses = read_tum_file(tp)
    n = len(stamps)
    if not vp.is_file():
        raise MapFormatError(f"{path}: {VIEWS} is missing (it says which camera and source frame "
                             f"each line of {TRAJECTORY} belongs to)")  # fmt: skip
    views, cameras = _read_views(vp, n)
    frames = _int_list(vp, views, "frame", n)
    visits = _int_list(vp, views, "visit", n)
    cam_ids = _int_list(vp, views, "camera", n)
    if n and (np.any(np.diff(visits) < 0) or cam_ids.max() >= len(cameras)):
        raise MapFormatError(f"{vp}: 'visit' must not decrease and 'camera' must index "
                             f"'cameras' ({len(cameras)} of them)")  # fmt: skip
    has = np.array(views["true_pose"], dtype=bool).reshape(n)
    true = np.full((n, 4, 4), np.nan)
    if has.any():
        if not gp.is_file():
            raise MapFormatError(f"{path}: {TRAJECTORY_GT} is missing, but {VIEWS} says "
                                 f"{int(has.sum())} lines have a true pose")  # fmt: skip
        gt_stamps, gt_poses = read_tum_file(gp)
        if len(gt_stamps) != int(has.sum()) or np.any(np.abs(gt_stamps - stamps[has]) > 1e-6):
            raise MapFormatError(f"{gp}: {len(gt_stamps)} poses, but {VIEWS} marks "
                                 f"{int(has.sum())} lines of {TRAJECTORY} as having a true pose "
                                 "(the timestamps must be those lines')")  # fmt: skip
        true[has] = gt_poses
    mapped = np.array(views.get("mapped", [True] * n), dtype=bool).reshape(n)
    return MapTrajectory(stamps, poses, frames, visits, cam_ids, cameras, true, mapped)
