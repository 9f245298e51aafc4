"""Run configuration: YAML (plain data) -> typed dataclasses, with ``--set`` overrides.

A run config has one section per component. Plugin sections (``source``, ``detector``,
``segmenter``, ``embedder``, ``renderer``, ``llm``) take ``type:`` to select the plugin; the other
keys map onto that plugin's config dataclass. Core sections (``mapping``, ``tracking``, ``update``,
``graph``) map onto the core dataclasses. Unknown keys, wrong types, missing required values and
unknown plugin names raise ConfigError naming the file and the key path.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import re
import types
import typing
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Union

import yaml

from gsg_core.errors import ConfigError
from gsg_core.registry import Registry

if TYPE_CHECKING:  # the section classes import torch kernels; core_sections() loads them on use
    from gsg_core.dynamic.changes import UpdateConfig
    from gsg_core.graph.scene_graph import GraphConfig
    from gsg_core.mapping.mapper import MappingConfig
    from gsg_core.mapping.tracking import TrackingConfig

_EXPONENT_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+$")
"""A number in exponent form without a dot (``1e-3``), which YAML 1.1 leaves a string."""

PLUGIN_SECTIONS = {
    "source": "source",
    "detector": "detector",
    "segmenter": "segmenter",
    "embedder": "embedder",
    "renderer": "renderer",
    "llm": "llm",
    "viewer": "viewer",
}
"""Config section -> plugin kind."""

DEFAULT_TYPES = {
    "source": "synthetic",
    "detector": "ground_truth",
    "segmenter": "none",
    "embedder": "label_text",
    "renderer": "auto",
    "llm": "rules",
    "viewer": "none",
}

RENDERER_PREFERENCE = ("gsplat", "cpu", "torch_reference")
"""``renderer.type: auto`` picks the first of these that is available here."""


@dataclass
class ComponentConfig:
    """A plugin section after resolution: the plugin name and its typed options."""

    type: str
    options: Any


def core_sections() -> dict[str, type]:
    """Core section name -> its config dataclass (each lives next to the code it configures)."""
    from gsg_core.dynamic.changes import UpdateConfig
    from gsg_core.graph.scene_graph import GraphConfig
    from gsg_core.mapping.mapper import MappingConfig
    from gsg_core.mapping.tracking import TrackingConfig

    return {
        "mapping": MappingConfig,
        "tracking": TrackingConfig,
        "update": UpdateConfig,
        "graph": GraphConfig,
    }


@dataclass
class RunConfig:
    """A whole resolved run configuration."""

    source: ComponentConfig
    detector: ComponentConfig
    segmenter: ComponentConfig
    embedder: ComponentConfig
    renderer: ComponentConfig
    llm: ComponentConfig
    viewer: ComponentConfig
    mapping: MappingConfig
    tracking: TrackingConfig
    update: UpdateConfig
    graph: GraphConfig
    origin: str = field(default="<defaults>", compare=False)
    """The file it came from, for messages."""


# ---------------------------------------------------------------------------------------------
# dict -> dataclass with type checking


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is not None:
        args = ", ".join(_type_name(a) for a in typing.get_args(tp))
        return f"{getattr(origin, '__name__', str(origin))}[{args}]"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, where: str) -> Any:
    """Check/convert ``value`` against annotation ``tp``; ConfigError naming ``where`` otherwise."""
    origin = typing.get_origin(tp)
    bad = ConfigError(f"{where}: expected {_type_name(tp)}, got {type(value).__name__} {value!r}")
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, where)
            except ConfigError:
                continue
        raise bad
    if origin is Literal:
        if value in typing.get_args(tp):
            return value
        raise ConfigError(f"{where}: expected one of {_type_name(tp)}, got {value!r}")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise bad
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            return tuple(
                _convert(v, a, f"{where}[{i}]")
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        item = args[0] if args else Any
        out = [_convert(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise bad
        kt, vt = typing.get_args(tp) or (Any, Any)
        return {
            _convert(k, kt, f"{where}.<key>"): _convert(v, vt, f"{where}.{k}")
            for k, v in value.items()
        }
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise bad
        return from_dict(tp, value, where)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(
                f"{where}: expected one of {[e.value for e in tp]}, got {value!r}"
            ) from None
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise bad
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str) and _EXPONENT_NUMBER.match(value.strip()):
            return float(value)  # YAML 1.1 reads 1e-3 (no dot) as a string
        raise bad
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise bad
    if tp is str:
        if isinstance(value, str):
            return value
        raise bad
    if tp is Path:
        if isinstance(value, (str, Path)):
            return Path(value)
        raise bad
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise bad
    return value


def from_dict(cls: type, data: dict, where: str) -> Any:
    """Build dataclass ``cls`` from ``data``; every key must be a field, every field typed."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of options, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        allowed = ", ".join(fields) or "(none)"
        raise ConfigError(f"{where}: unknown key '{unknown[0]}'; allowed keys: {allowed}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where else name
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], key)
        elif f.default is MISSING and f.default_factory is MISSING:
            raise ConfigError(f"{key}: required value is missing ({_type_name(hints[name])})")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def to_dict(obj: Any) -> Any:
    """Plain-data form of a config (dataclasses, enums, paths, tuples) for YAML/JSON output."""
    if isinstance(obj, ComponentConfig):
        return {"type": obj.type, **to_dict(obj.options)}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


# ---------------------------------------------------------------------------------------------
# files and overrides


def read_yaml(path: str | Path) -> dict:
    """Read a YAML config file as plain data; ConfigError for a missing or malformed file."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"config {p} is a directory, not a YAML file (e.g. configs/replica.yaml)")
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{p}: malformed YAML{at}: {problem}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a UTF-8 text file: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{p}: the top level must be a mapping of sections, got {type(data).__name__}"
        )
    return data


def apply_overrides(data: dict, overrides: list[str], origin: str = "--set") -> dict:
    """Apply ``section.key=value`` overrides (values parsed as YAML scalars/lists).

    Changing a plugin section's ``type`` drops the file's other keys of that section, since they
    belong to the previous plugin.
    """
    data = json.loads(json.dumps(data, default=str)) if data else {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{origin} {item!r}: expected section.key=value")
        key, raw = item.split("=", 1)
        parts = [p for p in key.strip().split(".") if p]
        if len(parts) < 2:
            raise ConfigError(f"{origin} {item!r}: key must be section.key (e.g. source.type)")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        node = data
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{origin} {item!r}: '{p}' is not a section")
            node = nxt
        if len(parts) == 2 and parts[1] == "type" and parts[0] in PLUGIN_SECTIONS:
            if node.get("type") not in (None, value):
                node.clear()
        node[parts[-1]] = value
    return data


def resolve(data: dict, registry: Registry, origin: str = "<config>") -> RunConfig:
    """Turn plain data into a RunConfig, checking every key against the selected plugins."""
    core = core_sections()
    allowed = [*PLUGIN_SECTIONS, *core]
    for section in data:
        if section not in allowed:
            raise ConfigError(
                f"{origin}: unknown section '{section}'; allowed sections: {', '.join(allowed)}"
            )
    kwargs: dict[str, Any] = {}
    for section, kind in PLUGIN_SECTIONS.items():
        body = data.get(section) or {}
        if not isinstance(body, dict):
            raise ConfigError(f"{origin}: {section}: expected a mapping with 'type', got {body!r}")
        body = dict(body)
        name = body.pop("type", DEFAULT_TYPES[section])
        if not isinstance(name, str):
            raise ConfigError(f"{origin}: {section}.type: expected a plugin name, got {name!r}")
        if section == "renderer" and name == "auto":
            name = pick_renderer(registry)
        spec = registry.get(kind, name, where=f"{origin}: {section}.type")
        options = from_dict(spec.config_cls, body, f"{origin}: {section}")
        kwargs[section] = ComponentConfig(name, options)
    for section, cls in core.items():
        kwargs[section] = from_dict(cls, data.get(section) or {}, f"{origin}: {section}")
    return RunConfig(**kwargs, origin=origin)


def pick_renderer(registry: Registry) -> str:
    for name in RENDERER_PREFERENCE:
        if name in registry.names("renderer") and registry.get("renderer", name).available().ok:
            return name
    known = registry.names("renderer")
    if not known:
        raise ConfigError("renderer.type: auto found no renderer plugin installed")
    return known[0]


def config_data(
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    *,
    base: dict | None = None,
    base_origin: str = "<defaults>",
) -> tuple[dict, str]:
    """The plain data of a run config and where it came from (for error messages): the YAML file
    at ``path``, else ``base`` (e.g. a saved map's resolved config, from ``base_origin``), else
    nothing (every section at its defaults); ``--set`` overrides on top."""
    if path is not None:
        data, origin = read_yaml(path), str(path)
    else:
        data, origin = dict(base or {}), base_origin
    if overrides:
        data = apply_overrides(data, list(overrides))
        origin = f"{origin} + --set"
    return data, origin


def load_run_config(
    path: str | Path | None = None,
    overrides: Sequence[str] | None = None,
    registry: Registry | None = None,
    *,
    base: dict | None = None,
    base_origin: str = "<defaults>",
) -> RunConfig:
    """The resolved RunConfig of :func:`config_data` (the one way every command builds its
    config)."""
    from gsg_core.registry import default_registry

    data, origin = config_data(path, overrides or (), base=base, base_origin=base_origin)
    return resolve(data, registry or default_registry(), origin)


def config_to_dict(config: RunConfig) -> dict[str, Any]:
    """A RunConfig as plain data: what ``config.yaml`` and a map's manifest hold."""
    return {s: to_dict(getattr(config, s)) for s in (*PLUGIN_SECTIONS, *core_sections())}


def write_resolved(config: RunConfig, out_dir: str | Path, name: str = "config.yaml") -> Path:
    """Write the resolved config next to the outputs (atomically)."""
    from gsg_core.io.atomic import atomic_write_text

    body = config_to_dict(config)
    return atomic_write_text(Path(out_dir) / name, yaml.safe_dump(body, sort_keys=False))
