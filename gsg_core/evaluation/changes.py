"""Match detected change events (``changes.jsonl``) to the true changes (``gt/changes.json``).

A true change is detected when an event of the corresponding type has the same label and lies
within ``max_distance`` metres of where the change happened:

- ``disappear``  <- a "disappeared" event whose centre is near ``before_center``;
- ``relocate``   <- a "moved" event whose ``previous_center`` is near ``before_center`` and whose
  ``center`` is near ``after_center``;
- ``appear``     <- an "appeared" event whose centre is near ``after_center``.

Matching is one-to-one and greedy by distance. Events that match no true change are false events.
A relocation is detected only by a "moved" event: the map makes one from a disappearance and an
appearance of one label (gsg_core.dynamic.changes.merge_moves). A relocation left as a separate
disappearance and appearance of its label does not count as detected; the two events are
counted under ``relocate_split`` instead of as false.

``gsg bench dynamic`` (per scene) and ``gsg eval changes`` (one map against a scene's
``gt/changes.json``) both score with :func:`match_changes` and report :meth:`ChangeMatch.report`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsg_core.ground_truth import SceneChange

GT_TO_EVENT = {"disappear": "disappeared", "relocate": "moved", "appear": "appeared"}
TYPES = ("disappear", "relocate", "appear")


@dataclass
class ChangeMatch:
    """Per-scene matching result."""

    total: dict[str, int] = field(default_factory=lambda: {t: 0 for t in TYPES})
    """True changes per type."""
    detected: dict[str, int] = field(default_factory=lambda: {t: 0 for t in TYPES})
    """True changes matched by an event of the right type."""
    false_events: int = 0
    """Events that match no true change."""
    relocate_split: int = 0
    """Relocations reported as a disappearance + an appearance (both events present)."""
    missed: list[dict] = field(default_factory=list)
    """The true changes not detected (type, label, object id)."""
    false: list[dict] = field(default_factory=list)
    """The false events."""

    def add(self, other: ChangeMatch) -> None:
        for t in TYPES:
            self.total[t] += other.total[t]
            self.detected[t] += other.detected[t]
        self.false_events += other.false_events
        self.relocate_split += other.relocate_split
        self.missed += other.missed
        self.false += other.false

    def report(self) -> dict:
        """The scores as plain data: true changes and detections per type, success rates, false
        events, split relocations, and the missed changes and false events themselves."""
        return {
            "changes": dict(self.total), "changes_total": sum(self.total.values()),
            "detected": dict(self.detected), "success_rate": self.rates(),
            "false_events": self.false_events, "relocations_split": self.relocate_split,
            "missed": list(self.missed), "false": list(self.false),
        }  # fmt: skip

    def rates(self) -> dict[str, float | None]:
        out: dict[str, float | None] = {
            t: (self.detected[t] / self.total[t] if self.total[t] else None) for t in TYPES
        }
        n = sum(self.total.values())
        out["total"] = sum(self.detected.values()) / n if n else None
        return out


def _d(a, b) -> float:
    if a is None or b is None:
        return float("inf")
    return float(np.linalg.norm(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)))


def _cost(gt: SceneChange, ev: dict, max_distance: float) -> float | None:
    if ev.get("type") != GT_TO_EVENT[gt.type] or ev.get("label") != gt.label:
        return None
    if gt.type == "disappear":
        c = _d(ev.get("center"), gt.before_center)
        return c if c <= max_distance else None
    if gt.type == "appear":
        c = _d(ev.get("center"), gt.after_center)
        return c if c <= max_distance else None
    c1 = _d(ev.get("previous_center"), gt.before_center)
    c2 = _d(ev.get("center"), gt.after_center)
    return c1 + c2 if (c1 <= max_distance and c2 <= max_distance) else None


def _unused(events: list[dict], used: set[int], kind: str, label: str,
            where: np.ndarray | None, max_distance: float) -> list[int]:  # fmt: skip
    """Indices of unused events of ``kind`` and ``label`` within ``max_distance`` of ``where``."""
    return [j for j, e in enumerate(events)
            if j not in used and e.get("type") == kind and e.get("label") == label
            and _d(e.get("center"), where) <= max_distance]  # fmt: skip


def match_changes(
    events: list[dict], truth: list[SceneChange], max_distance: float = 0.4
) -> ChangeMatch:
    """Match ``events`` (dicts as in changes.jsonl) to ``truth``; see the module docstring."""
    res = ChangeMatch()
    for t in truth:
        res.total[t.type] += 1
    pairs = []
    for i, t in enumerate(truth):
        for j, e in enumerate(events):
            c = _cost(t, e, max_distance)
            if c is not None:
                pairs.append((c, i, j))
    pairs.sort()
    used_t, used_e = set(), set()
    for _, i, j in pairs:
        if i in used_t or j in used_e:
            continue
        used_t.add(i)
        used_e.add(j)
        res.detected[truth[i].type] += 1
    # relocations split into a disappearance + an appearance
    for i, t in enumerate(truth):
        if i in used_t or t.type != "relocate":
            continue
        gone = _unused(events, used_e, "disappeared", t.label, t.before_center, max_distance)
        came = _unused(events, used_e, "appeared", t.label, t.after_center, max_distance)
        if gone and came:
            used_e.update((gone[0], came[0]))
            res.relocate_split += 1
    for i, t in enumerate(truth):
        if i not in used_t:
            res.missed.append({"type": t.type, "label": t.label, "object_id": t.object_id})
    for j, e in enumerate(events):
        if j not in used_e:
            res.false_events += 1
            res.false.append({k: e.get(k) for k in ("type", "label", "object_id", "center")})
    return res


EVENT_TYPES = tuple(GT_TO_EVENT.values())


def read_map_events(path: str | Path) -> list[dict]:
    """The events of a ``changes.jsonl``, checked: each line an object with ``type`` (one of
    :data:`EVENT_TYPES`), ``label``, and ``center`` (and, for 'moved', ``previous_center``) of 3
    numbers. Errors name the file and line."""
    from gsg_core.dynamic.changes import read_events
    from gsg_core.errors import MapFormatError

    path = Path(path)
    if not path.is_file():
        raise MapFormatError(f"{path}: file not found (only gsg update, or gsg run with "
                             "update.detect_changes, writes change events)")  # fmt: skip
    events = read_events(path)
    for n, e in enumerate(events, 1):
        where = f"{path}: event {n}"
        if not isinstance(e, dict):
            raise MapFormatError(f"{where}: expected a JSON object, got {type(e).__name__}")
        if e.get("type") not in EVENT_TYPES:
            raise MapFormatError(f"{where}: key 'type' must be one of {EVENT_TYPES}, "
                                 f"got {e.get('type')!r}")  # fmt: skip
        if not isinstance(e.get("label"), str):
            raise MapFormatError(f"{where}: key 'label' must be a string")
        keys = ("center", "previous_center") if e["type"] == "moved" else ("center",)
        for key in keys:
            v = e.get(key)
            if not (isinstance(v, list) and len(v) == 3
                    and all(isinstance(x, (int, float)) for x in v)):  # fmt: skip
                raise MapFormatError(f"{where}: key '{key}' must be 3 numbers, got {v!r}")
    return events


def changes_path(gt: str | Path) -> Path:
    """The ground-truth changes file: ``gt`` itself, or ``gt/gt/changes.json`` for a scene
    folder (the Replica layout that ``gsg synth --changed-out`` writes)."""
    from gsg_core.io.replica import CHANGES

    gt = Path(gt)
    return gt / CHANGES if gt.is_dir() else gt
