"""Run config: YAML -> typed dataclasses, errors that name file, key path and allowed values."""

from __future__ import annotations

import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest
import yaml

from gsg_core import hookimpl
from gsg_core.config import apply_overrides, from_dict, load_run_config, to_dict, write_resolved
from gsg_core.errors import ConfigError
from gsg_core.registry import PluginSpec, Registry


@dataclass
class Inner:
    """Nested options."""

    depth: float = 1.0
    """A nested value."""


@dataclass
class SourceCfg:
    """A fake source."""

    path: str = "data"
    """Dataset folder."""
    stride: int = 1
    """Take every n-th frame."""
    mode: Literal["fast", "exact"] = "fast"
    """How."""
    size: tuple[int, int] | None = None
    """Optional (w, h)."""
    inner: Inner = field(default_factory=Inner)
    """Nested section."""


@dataclass
class OtherSourceCfg:
    """Another fake source with a required key."""

    root: str
    """Required folder."""


@dataclass
class Empty:
    """No options."""


def _registry() -> Registry:
    reg = Registry()
    mk = lambda name, kind, cfg=Empty: PluginSpec(name, kind, cfg, lambda c: c, f"fake {kind}")  # noqa: E731
    mod = types.ModuleType("fake")
    mod.gsg_register_sources = hookimpl(
        lambda: [mk("synthetic", "source", SourceCfg), mk("other", "source", OtherSourceCfg)]
    )
    mod.gsg_register_detectors = hookimpl(
        lambda: [mk("ground_truth", "detector"), mk("none", "detector")]
    )
    mod.gsg_register_segmenters = hookimpl(lambda: [mk("none", "segmenter")])
    mod.gsg_register_embedders = hookimpl(lambda: [mk("label_text", "embedder")])
    mod.gsg_register_renderers = hookimpl(lambda: [mk("torch_reference", "renderer")])
    mod.gsg_register_llms = hookimpl(lambda: [mk("rules", "llm")])
    mod.gsg_register_viewers = hookimpl(lambda: [mk("none", "viewer")])
    reg.register_module(mod, "fake", "fake-dist")
    return reg


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "run.yaml"
    p.write_text(text)
    return p


def test_defaults_resolve_and_auto_renderer_picks_available():
    cfg = load_run_config(None, registry=_registry())
    assert cfg.source.type == "synthetic" and cfg.source.options == SourceCfg()
    assert cfg.renderer.type == "torch_reference"
    assert cfg.mapping.sim_threshold == 0.55 and cfg.mapping.visible_pixels == 200


def test_values_are_typed_and_nested(tmp_path):
    p = _write(
        tmp_path,
        "source:\n  stride: 3\n  mode: exact\n  size: [64, 48]\n  inner: {depth: 2}\nmapping:\n  w_geo: 1\n",
    )
    cfg = load_run_config(p, registry=_registry())
    assert cfg.source.options.stride == 3 and cfg.source.options.size == (64, 48)
    assert cfg.source.options.inner.depth == 2.0 and isinstance(
        cfg.source.options.inner.depth, float
    )
    assert cfg.mapping.w_geo == 1.0


def test_exponent_numbers_without_a_dot_are_floats(tmp_path):
    """YAML 1.1 reads 1e-3 as a string; a float option takes it as the number it means."""
    p = _write(tmp_path, "mapping:\n  w_geo: 5e-1\n  sim_threshold: 6E-1\n")
    cfg = load_run_config(p, registry=_registry())
    assert cfg.mapping.w_geo == 0.5 and cfg.mapping.sim_threshold == 0.6
    cfg = load_run_config(None, ["mapping.w_geo=2.5e-1"], registry=_registry())
    assert cfg.mapping.w_geo == 0.25
    with pytest.raises(ConfigError, match=r"mapping\.w_geo: expected float, got str 'e-3'"):
        load_run_config(None, ["mapping.w_geo=e-3"], registry=_registry())


def test_unknown_key_names_file_path_and_allowed_keys(tmp_path):
    p = _write(tmp_path, "source:\n  strid: 3\n")
    with pytest.raises(ConfigError) as exc:
        load_run_config(p, registry=_registry())
    msg = str(exc.value)
    assert str(p) in msg and "source" in msg and "'strid'" in msg
    assert "allowed keys: path, stride, mode, size, inner" in msg


def test_unknown_nested_key_has_full_path(tmp_path):
    p = _write(tmp_path, "source:\n  inner:\n    dpth: 3\n")
    with pytest.raises(
        ConfigError, match=r"source\.inner: unknown key 'dpth'; allowed keys: depth"
    ):
        load_run_config(p, registry=_registry())


def test_unknown_section(tmp_path):
    p = _write(tmp_path, "mappin:\n  w_geo: 1\n")
    with pytest.raises(
        ConfigError, match=r"unknown section 'mappin'; allowed sections: source, detector"
    ):
        load_run_config(p, registry=_registry())


@pytest.mark.parametrize(
    "text, match",
    [
        ("source:\n  stride: two\n", r"source\.stride: expected int, got str 'two'"),
        ("source:\n  stride: 1.5\n", r"source\.stride: expected int, got float"),
        ("source:\n  mode: slow\n", r"source\.mode: expected one of 'fast' \| 'exact', got 'slow'"),
        ("source:\n  size: [1, 2, 3]\n", r"source\.size: expected tuple\[int, int\] \| null"),
        ("mapping:\n  sim_threshold: high\n", r"mapping\.sim_threshold: expected float, got str"),
        ("tracking:\n  enabled: 3\n", r"tracking\.enabled: expected bool, got int 3"),
    ],
)
def test_wrong_type_names_key_and_expected_type(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as exc:
        load_run_config(p, registry=_registry())
    assert str(p) in str(exc.value)


def test_unknown_plugin_lists_known_ones(tmp_path):
    p = _write(tmp_path, "detector:\n  type: yolo\n")
    with pytest.raises(
        ConfigError,
        match=r"detector\.type: unknown detector plugin 'yolo'; known: ground_truth, none",
    ):
        load_run_config(p, registry=_registry())


def test_missing_required_value(tmp_path):
    p = _write(tmp_path, "source:\n  type: other\n")
    with pytest.raises(ConfigError, match=r"source\.root: required value is missing \(str\)"):
        load_run_config(p, registry=_registry())


def test_missing_file():
    with pytest.raises(ConfigError, match=r"config file not found: /nope/run\.yaml"):
        load_run_config("/nope/run.yaml", registry=_registry())


def test_malformed_yaml_names_line(tmp_path):
    p = _write(tmp_path, "source:\n  stride: [1, 2\nmapping: {}\n")
    with pytest.raises(ConfigError, match=rf"{p}: malformed YAML at line \d+, column \d+"):
        load_run_config(p, registry=_registry())


def test_top_level_must_be_mapping(tmp_path):
    p = _write(tmp_path, "- a\n- b\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_run_config(p, registry=_registry())


def test_set_overrides_parse_yaml_values_and_type_switch_drops_old_keys(tmp_path):
    p = _write(tmp_path, "source:\n  type: synthetic\n  stride: 2\n")
    cfg = load_run_config(p, ["source.stride=5", "mapping.w_geo=0.25"], registry=_registry())
    assert cfg.source.options.stride == 5 and cfg.mapping.w_geo == 0.25
    cfg = load_run_config(p, ["source.type=other", "source.root=/data"], registry=_registry())
    assert cfg.source.type == "other" and cfg.source.options.root == "/data"


@pytest.mark.parametrize("bad", ["sourcestride", "stride=3", "=3"])
def test_bad_override_syntax(bad):
    with pytest.raises(ConfigError, match="--set"):
        apply_overrides({}, [bad])


def test_unknown_key_from_set_is_an_error():
    with pytest.raises(ConfigError, match=r"--set: source: unknown key 'bogus'"):
        load_run_config(None, ["source.bogus=1"], registry=_registry())


def test_resolved_config_round_trips(tmp_path):
    reg = _registry()
    cfg = load_run_config(None, ["source.size=[8, 6]", "source.stride=4"], registry=reg)
    path = write_resolved(cfg, tmp_path / "out")
    data = yaml.safe_load(path.read_text())
    assert data["source"] == {
        "type": "synthetic",
        "path": "data",
        "stride": 4,
        "mode": "fast",
        "size": [8, 6],
        "inner": {"depth": 1.0},
    }
    again = load_run_config(path, registry=reg)
    assert to_dict(again.source) == to_dict(cfg.source) and again.mapping == cfg.mapping


def test_from_dict_rejects_non_mapping():
    with pytest.raises(ConfigError, match="expected a mapping of options, got list"):
        from_dict(SourceCfg, [1, 2], "source")
