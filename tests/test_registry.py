"""Plugin registry: entry-point discovery, spec validation, error naming, availability."""

from __future__ import annotations

import importlib.metadata as md
import json
import subprocess
import sys
import types
from dataclasses import dataclass

import pytest
from plugin_env import THIRDPARTY, env_with_paths, thirdparty_site, write_dist_info

from gsg_core import hookimpl
from gsg_core.errors import ConfigError, PluginLoadError, PluginUnavailableError
from gsg_core.registry import Availability, PluginSpec, Registry, requires_modules


@dataclass
class Cfg:
    """Test options."""

    k: int = 1
    """A number."""


class _Made:
    """A detector product that remembers its config's ``k``."""

    def __init__(self, cfg: Cfg) -> None:
        self.k = cfg.k

    def detect(self, frame):
        return []


def _module(name: str, **hooks) -> types.ModuleType:
    mod = types.ModuleType(name)
    for hook_name, fn in hooks.items():
        setattr(mod, hook_name, hookimpl(fn))
    return mod


def _spec(name="thing", kind="detector", **kw) -> PluginSpec:
    return PluginSpec(
        name,
        kind,
        kw.pop("config_cls", Cfg),
        kw.pop("factory", _Made),
        kw.pop("description", "a test plugin"),
        **kw,
    )


def test_builtin_plugins_are_found_through_entry_points():
    reg = Registry.load()
    entry = {ls.spec.name: ls for ls in reg.all() if ls.spec.kind == "detector"}
    assert "none" in entry
    assert entry["none"].distribution == "gsg"
    assert entry["none"].entry_point == "detectors"


def test_register_create_and_unknown_name_lists_known():
    reg = Registry()
    reg.register_module(
        _module("m1", gsg_register_detectors=lambda: [_spec("a"), _spec("b")]), "m1", "dist1"
    )
    assert reg.names("detector") == ["a", "b"]
    assert reg.create("detector", "a", Cfg(k=7)).k == 7
    with pytest.raises(ConfigError, match=r"unknown detector plugin 'zzz'; known: a, b"):
        reg.get("detector", "zzz")


def test_duplicate_name_names_both_entry_points():
    reg = Registry()
    reg.register_module(
        _module("m1", gsg_register_detectors=lambda: [_spec("a")]), "first", "dist1"
    )
    with pytest.raises(PluginLoadError, match=r"duplicate detector plugin 'a'.*second.*first"):
        reg.register_module(
            _module("m2", gsg_register_detectors=lambda: [_spec("a")]), "second", "dist2"
        )


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda: [_spec(kind="renderer")], "has kind 'renderer', expected 'detector'"),
        (lambda: ["not a spec"], "expected PluginSpec"),
        (lambda: [_spec(config_cls=dict)], "config_cls must be a dataclass"),
        (lambda: [_spec(name="bad name!")], "bad plugin name"),
        (lambda: [_spec(description="")], "description is empty"),
    ],
)
def test_bad_specs_raise_plugin_load_error_naming_entry_point(bad, match):
    reg = Registry()
    with pytest.raises(PluginLoadError, match=match) as exc:
        reg.register_module(_module("m", gsg_register_detectors=bad), "myplugin", "mydist")
    assert "myplugin" in str(exc.value) and "mydist" in str(exc.value)


def test_hook_that_raises_is_named():
    def boom():
        raise RuntimeError("kaboom")

    reg = Registry()
    with pytest.raises(
        PluginLoadError, match=r"'myplugin'.*gsg_register_detectors raised RuntimeError: kaboom"
    ):
        reg.register_module(_module("m", gsg_register_detectors=boom), "myplugin", "mydist")


def test_unavailable_plugin_says_why():
    reg = Registry()
    spec = _spec("gpuonly", available=lambda: Availability(False, "CUDA is not available"))
    reg.register_module(_module("m", gsg_register_detectors=lambda: [spec]), "m", "d")
    with pytest.raises(PluginUnavailableError, match="not available here: CUDA is not available"):
        reg.create("detector", "gpuonly", Cfg())


def test_requires_modules_finds_without_importing(tmp_path, monkeypatch):
    (tmp_path / "gsg_probe_target.py").write_text("raise ImportError('libfoo.so: cannot open')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert requires_modules("gsg_probe_target")().ok
    assert "gsg_probe_target" not in sys.modules
    missing = requires_modules("gsg_probe_target", "gsg_no_such_module_x", extra="onnx")()
    assert not missing.ok
    assert missing.reason == (
        "cannot import gsg_no_such_module_x: not installed (pip install 'gsg[onnx]')"
    )


def _load_from(site, monkeypatch) -> Registry:
    monkeypatch.syspath_prepend(str(site))
    eps = [
        ep
        for dist in md.distributions(path=[str(site)])
        for ep in dist.entry_points
        if ep.group == "gsg"
    ]
    return Registry.load(entry_points=eps)


def test_misspelled_hook_fails_loudly(tmp_path, monkeypatch):
    pkg = tmp_path / "typo_plugin.py"
    pkg.write_text(
        "from gsg_core import hookimpl\n"
        "@hookimpl\n"
        "def gsg_register_detector():\n"  # missing 's'
        "    return []\n"
    )
    write_dist_info(tmp_path, "typo-plugin", {"typo": "typo_plugin"})
    with pytest.raises(PluginLoadError, match="gsg_register_detector"):
        _load_from(tmp_path, monkeypatch)


def test_broken_third_party_plugin_warns_and_is_named_when_selected(tmp_path, monkeypatch, caplog):
    (tmp_path / "broken_plugin.py").write_text("raise ImportError('needs libfoo.so')\n")
    write_dist_info(tmp_path, "broken-plugin", {"broken": "broken_plugin"})
    reg = _load_from(tmp_path, monkeypatch)
    assert [b.entry_point for b in reg.broken] == ["broken"]
    assert "broken-plugin" in caplog.text and "needs libfoo.so" in caplog.text
    with pytest.raises(
        PluginLoadError, match=r"unknown detector plugin 'foo'.*broken \(broken-plugin\).*libfoo"
    ):
        reg.get("detector", "foo")


def test_thirdparty_plugin_is_discovered_and_used(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(THIRDPARTY))
    reg = _load_from(thirdparty_site(tmp_path), monkeypatch)
    ls = {x.spec.name: x for x in reg.all()}["example_red"]
    assert ls.distribution == "gsg-example-detector"
    import numpy as np

    from gsg_core.types import Camera, Frame

    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[5:10, 8:20] = (220, 30, 30)
    frame = Frame(0, 0.0, rgb, np.ones((20, 30), np.float32), Camera(20, 20, 15, 10, 30, 20))
    det = reg.create("detector", "example_red", ls.spec.config_cls())
    (d,) = det.detect(frame)
    assert d.box.tolist() == [8, 5, 20, 10] and d.mask.sum() == 60


HALF_PLUGIN = """
from dataclasses import dataclass

import numpy as np

from gsg_core import hookimpl
from gsg_core.registry import PluginSpec
from gsg_core.rendering import BackendRenderer, RenderOutput


@dataclass
class NoOptions:
    \"\"\"No options.\"\"\"


@dataclass
class GainOptions:
    gain: int = 3


@dataclass
class TileOptions:
    tiles: int = 16


def gain_render(gaussians, camera, pose, *, outputs, subset, gain=1):
    \"\"\"Reports its ``gain`` option as ``blended_pairs``.\"\"\"
    return RenderOutput(blended_pairs=gain)


class TextOnly:
    \"\"\"Embeds text but has no detection embedding and no ``dim``.\"\"\"

    def embed_text(self, texts):
        return np.zeros((len(texts), 4), np.float32)


class Complete(TextOnly):
    dim = 4

    def embed_detections(self, frame, detections):
        return detections


class NamelessRenderer:
    def render(self, gaussians, camera, pose, *, outputs=None, subset=None):
        raise AssertionError("never called")


class LazySource:
    \"\"\"A frame source whose camera is only known once it has been opened.\"\"\"

    @property
    def camera(self):
        raise AssertionError("the registry must not call properties")

    def __iter__(self):
        return iter(())

    def __len__(self):
        return 0


def needs_libfoo(cfg):
    import gsg_no_such_module_libfoo  # noqa: F401


@hookimpl
def gsg_register_embedders():
    return [
        PluginSpec("half", "embedder", NoOptions, lambda c: TextOnly(), "text only"),
        PluginSpec("complete", "embedder", NoOptions, lambda c: Complete(), "complete"),
        PluginSpec("libfoo", "embedder", NoOptions, needs_libfoo, "needs libfoo"),
    ]


@hookimpl
def gsg_register_renderers():
    return [
        PluginSpec("nameless", "renderer", NoOptions, lambda c: NamelessRenderer(), "x"),
        PluginSpec(
            "gain", "renderer", GainOptions, lambda c: BackendRenderer("gain", gain_render, c), "x"
        ),
        PluginSpec(
            "tiles", "renderer", TileOptions, lambda c: BackendRenderer("tiles", gain_render, c), "x"
        ),
    ]


@hookimpl
def gsg_register_sources():
    return [PluginSpec("lazy", "source", NoOptions, lambda c: LazySource(), "lazy camera")]
"""


@pytest.fixture
def half_registry(tmp_path, monkeypatch) -> Registry:
    """A registry of the built-in plugins plus the third-party ``gsg_half_plugin``."""
    (tmp_path / "gsg_half_plugin.py").write_text(HALF_PLUGIN)
    write_dist_info(tmp_path, "gsg-half-plugin", {"half": "gsg_half_plugin"})
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [ep for ep in md.entry_points(group="gsg") if ep.dist and ep.dist.name == "gsg"]
    eps += [ep for d in md.distributions(path=[str(tmp_path)]) for ep in d.entry_points]
    return Registry.load(entry_points=eps)


def test_create_names_what_a_product_lacks(half_registry):
    reg = half_registry
    cfg = reg.get("embedder", "half").config_cls()
    with pytest.raises(PluginLoadError) as exc:
        reg.create("embedder", "half", cfg)
    assert str(exc.value) == (
        "embedder plugin 'half' (entry point 'half', distribution gsg-half-plugin): the TextOnly "
        "its factory returned is not a gsg_core.interfaces.Embedder: missing attribute dim, "
        "method embed_detections"
    )
    assert reg.create("embedder", "complete", cfg).dim == 4
    with pytest.raises(PluginLoadError, match="renderer plugin 'nameless'.*not a gsg_core.rendering.Renderer: "
                       r"missing attribute name$"):  # fmt: skip
        reg.create("renderer", "nameless", cfg)
    assert len(reg.create("source", "lazy", cfg)) == 0  # its camera property was not called


def test_backend_renderer_binds_the_config_fields(half_registry):
    reg = half_registry
    r = reg.create("renderer", "gain", reg.get("renderer", "gain").config_cls(gain=5))
    assert r.name == "gain"
    assert r.render(None, None, None).blended_pairs == 5
    with pytest.raises(
        PluginLoadError,
        match=r"renderer 'tiles': the options \['tiles'\] of TileOptions do not fit "
        r"gsg_half_plugin.gain_render: got an unexpected keyword argument 'tiles'",
    ):
        reg.create("renderer", "tiles", reg.get("renderer", "tiles").config_cls())


def test_factory_import_error_is_unavailable(half_registry):
    cfg = half_registry.get("embedder", "libfoo").config_cls()
    with pytest.raises(
        PluginUnavailableError,
        match="embedder plugin 'libfoo' is not available here: ModuleNotFoundError: "
        "No module named 'gsg_no_such_module_libfoo'",
    ):
        half_registry.create("embedder", "libfoo", cfg)


def test_run_config_with_an_incomplete_plugin_fails_while_building(half_registry):
    from gsg_core.config import load_run_config
    from gsg_core.pipeline import build

    cfg = load_run_config(None, ["embedder.type=half"], registry=half_registry)
    with pytest.raises(PluginLoadError, match="embedder plugin 'half'.*missing attribute dim"):
        build(cfg, half_registry)


def test_gsg_plugins_json_lists_builtin_and_thirdparty(tmp_path):
    thirdparty_site(tmp_path)
    out = subprocess.run(
        [sys.executable, "-m", "gsg_core.cli.main", "plugins", "--json"],
        capture_output=True,
        text=True,
        env=env_with_paths(tmp_path, THIRDPARTY),
        check=True,
    )
    rows = json.loads(out.stdout)["plugins"]
    by = {(r["kind"], r["name"]): r for r in rows}
    assert by[("detector", "example_red")]["distribution"] == "gsg-example-detector"
    assert by[("detector", "none")]["distribution"] == "gsg"
    assert all(isinstance(r["available"], bool) for r in rows)
    assert all(r["available"] or r["reason"] for r in rows)


def _write_red_square_replica(root) -> None:
    """3 frames of a grey wall 2 m away with a red square on it, NICE-SLAM Replica layout."""
    import cv2
    import numpy as np

    (root / "results").mkdir(parents=True)
    W, H = 64, 48
    rgb = np.full((H, W, 3), 128, np.uint8)
    rgb[14:34, 20:44] = (220, 30, 30)
    poses = []
    for i in range(3):
        cv2.imwrite(
            str(root / "results" / f"frame{i:06d}.jpg"),
            rgb[..., ::-1],
            [cv2.IMWRITE_JPEG_QUALITY, 98],
        )
        cv2.imwrite(
            str(root / "results" / f"depth{i:06d}.png"),
            np.full((H, W), int(2.0 * 6553.5), np.uint16),
        )
        T = np.eye(4)
        T[0, 3] = 0.002 * i
        poses.append(" ".join(f"{v:.9f}" for v in T.reshape(-1)))
    (root / "traj.txt").write_text("\n".join(poses) + "\n")
    (root / "cam_params.json").write_text(
        json.dumps(
            {
                "camera": {
                    "w": W,
                    "h": H,
                    "fx": 50.0,
                    "fy": 50.0,
                    "cx": 32.0,
                    "cy": 24.0,
                    "scale": 6553.5,
                }
            }
        )
    )


@pytest.mark.slow
def test_a_run_selects_and_uses_the_thirdparty_detector(tmp_path):
    """The integrator's path end to end: installed entry point -> selected by --set -> in the map."""
    site = thirdparty_site(tmp_path / "site")
    data = tmp_path / "data"
    _write_red_square_replica(data)
    out = tmp_path / "map"
    env = env_with_paths(site, THIRDPARTY)
    env["GSG_EXAMPLE_FRAME_LOG"] = str(tmp_path / "frames.log")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gsg_core.cli.main",
            "run",
            "--json",
            "--out",
            str(out),
            "--set",
            "source.type=replica",
            "--set",
            f"source.path={data}",
            "--set",
            "detector.type=example_red",
            "--set",
            "detector.min_area=50",
            "--set",
            "renderer.type=torch_reference",
            "--set",
            "mapping.visible_pixels=50",
            "--set",
            "mapping.iterations=3",
            "--set",
            "mapping.iterations_first=5",
            "--set",
            "mapping.final_iterations=0",
            "--set",
            "mapping.subsample=2",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    objects = json.loads((out / "objects.json").read_text())
    assert [o["label"] for o in objects] == ["red thing"]
    assert objects[0]["n_obs"] == 3 and objects[0]["n_gaussians"] > 0
    written = (out / "config.yaml").read_text()
    assert "example_red" in written and "min_area: 50" in written
    # the plugin's run-phase hook saw every mapped frame, with the map growing to one object
    lines = [ln.split() for ln in (tmp_path / "frames.log").read_text().splitlines()]
    assert [int(ln[0]) for ln in lines] == [0, 1, 2]
    assert int(lines[-1][1]) > 0 and int(lines[-1][2]) == 1
