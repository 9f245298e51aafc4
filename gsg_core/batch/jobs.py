"""The jobs file of ``gsg batch`` (YAML, plain data) and the jobs it stands for.

A jobs file lists scenes (recordings by path or glob, synthetic scenes by preset and seed),
config variants (named ``--set`` overrides) and the steps every job runs; each scene × variant is
one :class:`Job` whose folder is ``DIR/<scene>/<variant>/``. Every key is a field of one of the
dataclasses below; an unknown key, a wrong type or a missing value is a ConfigError naming the
file and the key (``jobs.yaml: scenes[1]: unknown key 'seeds'``). Each job's run config is
resolved here, before any job starts, so a config error stops the batch at once (exit 2).

Relative paths of the jobs file (``path``, ``after``, ``config``) are relative to the folder of
the jobs file; paths inside ``set`` overrides and inside config files are read as ``gsg run``
reads them (relative to the current folder). Every relative path option of a resolved source,
detector, segmenter, embedder, renderer or LLM section is made absolute, so a job reads the same
files from whatever folder a worker runs in.
"""

from __future__ import annotations

import copy
import dataclasses
import glob
import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gsg_core.batch.steps import STEPS
from gsg_core.batch.tables import TABLE_FILES
from gsg_core.config import PLUGIN_SECTIONS, config_data, from_dict, read_yaml, resolve
from gsg_core.errors import ConfigError
from gsg_core.registry import Registry, default_registry

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
"""A scene or variant name: it becomes a folder name (``DIR/<scene>/<variant>``)."""

RESERVED_NAMES = frozenset(TABLE_FILES)
"""Names a scene may not have: the batch's own files in DIR."""


@dataclass
class SceneEntry:
    """One entry of ``scenes:``: a recording (a path or a glob) or a synthetic scene."""

    source: str = "synthetic"
    """The source plugin (``source.type``): synthetic, replica, scannet, tum, sevenscenes, mcap,
    ... (``gsg plugins`` lists them)."""
    path: str | None = None
    """The recording (folder or file) of every source but ``synthetic``. A glob (``*``, ``?``,
    ``[...]``) gives one scene per match, in sorted order; it must match something."""
    preset: str | None = None
    """``synthetic`` only: the scene preset (``source.preset``: small, medium, large)."""
    seed: int | list[int] | None = None
    """``synthetic`` only: the scene seed (``source.seed``); a list gives one scene per seed."""
    name: str | None = None
    """The scene's row in the tables and its folder ``DIR/<name>``. Default: the recording's
    file or folder name (each glob match its own), or ``synthetic-<preset>-<seed>``. Only for an
    entry that gives one scene."""
    set: list[str] = field(default_factory=list)
    """``--set section.key=value`` overrides for this scene's jobs, applied after the scene's
    source (``source.type``, ``source.path`` or preset and seed) and the top-level ``set``, and
    before the variant's."""
    after: str | None = None
    """The changed visit that the ``update`` step maps onto the run's map: a recording of the
    same source type. ``{name}`` is replaced by the scene's name (``data/{name}_after``)."""
    after_set: list[str] = field(default_factory=list)
    """``--set`` overrides of the ``update`` step only, on top of the run's (a synthetic scene's
    changed visit: ``source.visit=after``, ``source.disappear=2``, ...)."""


@dataclass
class VariantEntry:
    """One entry of ``variants:``: a named set of config overrides, a column group of the
    tables."""

    name: str
    """The variant's folder ``DIR/<scene>/<name>`` and its columns in the tables."""
    config: str | None = None
    """Run config file (YAML) of this variant; default: the top-level ``config``."""
    set: list[str] = field(default_factory=list)
    """``--set`` overrides of this variant, applied last (they win over the scene's)."""


@dataclass
class EvalOptions:
    """Options of the evaluation steps (the ``eval:`` section)."""

    recon_train_every: int = 1
    """``eval recon``: evaluate every K-th training view (``gsg eval recon --train-every``)."""
    graph_margin: float = 0.1
    """``eval graph``: a map object matches a true object when its centre lies in the true box
    grown by this margin, metres (``gsg eval graph --margin``)."""
    changes_max_distance: float = 0.4
    """``eval changes``: an event matches a true change within this distance, metres."""

    def __post_init__(self) -> None:
        if self.recon_train_every < 1:
            raise ConfigError(f"eval.recon_train_every must be >= 1, got {self.recon_train_every}")
        if self.graph_margin < 0 or self.changes_max_distance <= 0:
            raise ConfigError("eval.graph_margin must be >= 0 and eval.changes_max_distance > 0")


@dataclass
class JobsFile:
    """The whole jobs file."""

    scenes: list[SceneEntry]
    """The scenes (rows of the tables)."""
    variants: list[VariantEntry] = field(default_factory=lambda: [VariantEntry("default")])
    """The config variants (column groups); default: one variant ``default`` without
    overrides."""
    steps: list[str] = field(default_factory=lambda: ["run"])
    """What every job does, in order: ``run`` first, then any of ``update``, ``eval recon``,
    ``eval semseg``, ``eval graph``, ``eval changes`` (each at most once; docs/batch.md)."""
    config: str | None = None
    """Run config file (YAML) of every variant that names none; default: gsg's defaults."""
    set: list[str] = field(default_factory=list)
    """``--set`` overrides of every job, applied right after the scene's source."""
    eval: EvalOptions = field(default_factory=EvalOptions)
    """Options of the evaluation steps."""


@dataclass
class Job:
    """One scene × variant: everything a worker needs, as plain data."""

    scene: str
    variant: str
    folder: Path
    """``DIR/<scene>/<variant>``, absolute."""
    config: dict[str, Any]
    """The run config as plain data (a config file's content plus the overrides), its relative
    path options made absolute; resolved again by the worker (``renderer.type: auto`` picks the
    worker's renderer)."""
    update_config: dict[str, Any] | None
    """The ``update`` step's config (None without that step)."""
    steps: list[str]
    eval: dict[str, Any]
    source_paths: list[tuple[str, str]] = field(default_factory=list)
    """(label, path) of every path option of the run's and the update's sources (the inputs a
    job's output must not nest with)."""

    @property
    def name(self) -> str:
        return f"{self.scene}/{self.variant}"

    def key(self) -> str:
        """A digest of what the job computes: a finished result with another key is stale."""
        body = [self.config, self.update_config, self.steps, self.eval]
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]

    def to_data(self) -> dict[str, Any]:
        """The job as plain data (what a Ray task receives)."""
        d = dataclasses.asdict(self)
        d["folder"] = str(self.folder)
        d["key"] = self.key()
        return d


# ---------------------------------------------------------------------------------------------
# reading the file


def read_jobs_file(path: str | Path) -> JobsFile:
    """Parse and check a jobs file; ConfigError naming the file and the key."""
    p = Path(path)
    data = read_yaml(p)
    allowed = [f.name for f in dataclasses.fields(JobsFile)]
    for key in data:
        if key not in allowed:
            raise ConfigError(f"{p}: unknown key '{key}'; allowed keys: {', '.join(allowed)}")
    try:
        jf = from_dict(JobsFile, data, "")
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    jf.steps = check_steps(jf.steps, p)
    if not jf.scenes:
        raise ConfigError(f"{p}: scenes: the list is empty")
    if not jf.variants:
        raise ConfigError(f"{p}: variants: the list is empty (leave the key out for one variant)")
    seen: dict[str, int] = {}
    for i, v in enumerate(jf.variants):
        check_name(v.name, f"{p}: variants[{i}].name")
        if v.name in seen:
            raise ConfigError(f"{p}: variants[{i}].name: '{v.name}' is also variants[{seen[v.name]}]")
        seen[v.name] = i
    return jf


def check_steps(steps: list[str], where: Path) -> list[str]:
    """The steps with spaces normalised; ``run`` first, each step once, only known steps."""
    out = []
    for i, s in enumerate(steps):
        step = " ".join(s.split())
        if step not in STEPS:
            raise ConfigError(f"{where}: steps[{i}]: unknown step {s!r}; known steps: "
                              f"{', '.join(STEPS)}")  # fmt: skip
        if step in out:
            raise ConfigError(f"{where}: steps[{i}]: {step!r} is listed twice")
        out.append(step)
    if not out or out[0] != "run":
        raise ConfigError(f"{where}: steps: the first step must be 'run' (every job maps first)")
    return out


def check_name(name: str, where: str) -> str:
    if not NAME.fullmatch(name) or name in RESERVED_NAMES:
        raise ConfigError(f"{where}: {name!r} cannot be a folder name of the batch (letters, "
                          "digits, '.', '_', '-', not starting with '.' or '-', and none of "
                          f"{', '.join(sorted(RESERVED_NAMES))})")  # fmt: skip
    return name


# ---------------------------------------------------------------------------------------------
# scenes


@dataclass
class Scene:
    """One expanded scene: its name and the overrides that select its recording."""

    name: str
    select: list[str]
    """``source.type=...`` and ``source.path=...`` (or preset/seed) overrides."""
    entry: SceneEntry
    where: str
    """``FILE: scenes[i]``, for messages."""


def _is_glob(s: str) -> bool:
    return any(c in s for c in "*?[")


def _under(base: Path, p: str) -> Path:
    q = Path(p).expanduser()
    return q if q.is_absolute() else (base / q).resolve()


def expand_scenes(jf: JobsFile, base: Path, origin: Path) -> list[Scene]:
    """Every scene of the file, in order: globs expanded, seed lists split, names checked
    (unique)."""
    out: list[Scene] = []
    for i, e in enumerate(jf.scenes):
        where = f"{origin}: scenes[{i}]"
        out += _expand_one(e, base, where)
    names: dict[str, str] = {}
    for s in out:
        if s.name in names:
            raise ConfigError(f"{s.where}: scene name '{s.name}' is also that of {names[s.name]}; "
                              "give the entries a distinct name:")  # fmt: skip
        names[s.name] = s.where
    return out


def _expand_one(e: SceneEntry, base: Path, where: str) -> list[Scene]:
    src = f"source.type={e.source}"
    if e.source == "synthetic":
        if e.path is not None:
            raise ConfigError(f"{where}.path: a synthetic scene has no path (use preset and seed)")
        seeds = e.seed if isinstance(e.seed, list) else [e.seed]
        if not seeds:
            raise ConfigError(f"{where}.seed: the list is empty")
        if e.name is not None and len(seeds) > 1:
            raise ConfigError(f"{where}.name: one name for {len(seeds)} seeds; leave it out")
        found = []
        for seed in seeds:
            sel = [src, *([f"source.preset={e.preset}"] if e.preset is not None else []),
                   *([f"source.seed={seed}"] if seed is not None else [])]  # fmt: skip
            default = f"synthetic-{e.preset or 'default'}-{0 if seed is None else seed}"
            name = check_name(e.name or default, f"{where}.name")
            found.append(Scene(name, sel, e, where))
        return found
    if e.preset is not None or e.seed is not None:
        raise ConfigError(f"{where}: preset and seed are options of a synthetic scene, not of "
                          f"source '{e.source}'")  # fmt: skip
    if e.path is None:
        raise ConfigError(f"{where}.path: required for source '{e.source}'")
    pattern = _under(base, e.path)
    if _is_glob(e.path):
        matches = [Path(m) for m in sorted(glob.glob(str(pattern)))]
        if not matches:
            raise ConfigError(f"{where}.path: {e.path!r} matches nothing (looked for {pattern})")
    else:
        if not pattern.exists():
            raise ConfigError(f"{where}.path: {pattern} does not exist")
        matches = [pattern]
    if e.name is not None and len(matches) > 1:
        raise ConfigError(f"{where}.name: one name for {len(matches)} matches of {e.path!r}")
    return [Scene(check_name(e.name or m.name, f"{where}.name (or the file name {m.name!r})"),
                  [src, f"source.path={m}"], e, where) for m in matches]  # fmt: skip


# ---------------------------------------------------------------------------------------------
# jobs


def build_jobs(path: str | Path, out: str | Path, registry: Registry | None = None) -> list[Job]:
    """The jobs of the jobs file at ``path`` writing under ``out``: scenes × variants, in order,
    every config resolved (ConfigError on the first that does not resolve)."""
    p = Path(path)
    jf = read_jobs_file(p)
    base = p.resolve().parent
    reg = registry or default_registry()
    out_dir = Path(out).resolve()
    scenes = expand_scenes(jf, base, p)
    needs_update = "update" in jf.steps
    jobs = []
    for scene in scenes:
        if needs_update and scene.entry.after is None and not scene.entry.after_set:
            raise ConfigError(f"{scene.where}: step 'update' needs the scene's changed visit: "
                              "give 'after' (its recording) or 'after_set' (overrides)")  # fmt: skip
        for v in jf.variants:
            cfg_file = v.config if v.config is not None else jf.config
            cfg_path = _under(base, cfg_file) if cfg_file is not None else None
            overrides = [*scene.select, *jf.set, *scene.entry.set, *v.set]
            where = f"{p}: scene {scene.name}, variant {v.name}"
            config, paths = _job_config(cfg_path, overrides, reg, where)
            update, upaths = None, []
            if needs_update:
                after = []
                if scene.entry.after is not None:
                    rec = _under(base, scene.entry.after.replace("{name}", scene.name))
                    if not rec.exists():
                        raise ConfigError(f"{scene.where}.after: {rec} does not exist")
                    after = [f"source.path={rec}"]
                update, upaths = _job_config(cfg_path, [*overrides, *after, *scene.entry.after_set],
                                             reg, f"{where}, step update",
                                             "the update's ")  # fmt: skip
            jobs.append(Job(scene.name, v.name, out_dir / scene.name / v.name, config, update,
                            list(jf.steps), dataclasses.asdict(jf.eval), [*paths, *upaths]))  # fmt: skip
    return jobs


def _job_config(cfg_path: Path | None, overrides: list[str], reg: Registry, where: str,
                label: str = "the source's ") -> tuple[dict, list[tuple[str, str]]]:  # fmt: skip
    """The plain data of one job's config, checked by resolving it, with its relative path
    options made absolute; and the source's (label, path) inputs."""
    try:
        data, origin = config_data(cfg_path, overrides)
        config = resolve(data, reg, origin)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    data = copy.deepcopy(data)
    sources = []
    for section in PLUGIN_SECTIONS:
        opts = getattr(config, section).options
        if not dataclasses.is_dataclass(opts):
            continue
        for f in dataclasses.fields(opts):
            value = getattr(opts, f.name)
            if not isinstance(value, Path):
                continue
            absolute = value.expanduser().resolve()
            if absolute != value:
                data[section] = {**(data.get(section) or {}), f.name: str(absolute)}
            if section == "source":
                sources.append((f"{label}source.{f.name}", str(absolute)))
    return data, sources
