"""Make synthetic sequences through the registry (no import of gsg_plugins) and write them to disk.

Used by ``gsg synth`` and the benchmarks: a sequence is the ``synthetic`` source plugin built from
a plain options dict, written in the Replica layout with its ground truth
(:func:`gsg_core.io.replica.write_replica_sequence`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gsg_core.config import from_dict
from gsg_core.errors import ConfigError
from gsg_core.ground_truth import SceneGroundTruth
from gsg_core.io.replica import WrittenSequence, write_replica_sequence
from gsg_core.registry import Registry, default_registry

EDIT_KEYS = ("disappear", "relocate", "appear", "move_assets")


def make_source(
    options: dict[str, Any],
    registry: Registry | None = None,
    name: str = "synthetic",
    where: str = "source",
):
    """Build source plugin ``name`` from plain ``options`` (checked against its config dataclass)."""
    reg = registry or default_registry()
    spec = reg.get("source", name, where=where)
    cfg = from_dict(spec.config_cls, dict(options), where)
    return reg.create("source", name, cfg)


def source_ground_truth(source: Any) -> SceneGroundTruth | None:
    """``source.ground_truth()`` where the source has one, else None."""
    fn = getattr(source, "ground_truth", None)
    return fn() if callable(fn) else None


def export_source(source: Any, out_dir: str | Path) -> WrittenSequence:
    """Write every frame of ``source`` and its ground truth (if any) in the Replica layout."""
    return write_replica_sequence(out_dir, iter(source), source_ground_truth(source))


@dataclass
class SynthResult:
    before: WrittenSequence
    after: WrittenSequence | None


def synthesize(
    options: dict[str, Any],
    out: str | Path,
    changed_out: str | Path | None = None,
    edits: dict[str, int] | None = None,
    registry: Registry | None = None,
) -> SynthResult:
    """Write the scene of ``options`` to ``out`` and, with ``changed_out``, the same room after
    ``edits`` (keys of EDIT_KEYS) along a new trajectory to ``changed_out``."""
    edits = dict(edits or {})
    bad = [k for k in edits if k not in EDIT_KEYS]
    if bad:
        raise ConfigError(f"unknown edit '{bad[0]}'; edits: {', '.join(EDIT_KEYS)}")
    if edits and changed_out is None and any(edits.values()):
        raise ConfigError(
            "edits (--disappear/--relocate/--appear/--move-assets) need --changed-out DIR"
        )
    if changed_out is not None and Path(changed_out).resolve() == Path(out).resolve():
        raise ConfigError(f"--changed-out must differ from --out ({out})")
    before = export_source(make_source({**options, "visit": "before"}, registry), out)
    after = None
    if changed_out is not None:
        after = export_source(
            make_source({**options, **edits, "visit": "after"}, registry), changed_out
        )
    return SynthResult(before, after)
