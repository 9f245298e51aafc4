"""The plugin registry: loads ``gsg`` entry points through pluggy and indexes specs by kind/name.

Loading the registry and asking every plugin whether it is available (``gsg plugins``) import the
plugin modules only: model and kernel libraries (numba, gsplat, onnxruntime, open_clip,
pyrealsense2, mcap) are imported by the factories, so :meth:`Registry.create` is where one that
fails to load is reported.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata as md
import importlib.util
import inspect
import logging
import sys
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import pluggy

from gsg_core import hookspecs
from gsg_core.errors import ConfigError, PluginLoadError, PluginUnavailableError

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "gsg"
KINDS = tuple(hookspecs.REGISTRATION_HOOKS)
BUILTIN_DISTRIBUTION = "gsg"


@dataclass(frozen=True)
class Availability:
    """Whether a plugin can run here; ``reason`` says why not."""

    ok: bool
    reason: str = ""


def always_available() -> Availability:
    return Availability(True)


def requires_modules(*modules: str, extra: str | None = None) -> Callable[[], Availability]:
    """An ``available()`` probe: every one of ``modules`` (top-level names) is installed.

    It finds them on the path without importing them, so that listing the plugins loads no model
    library. One that is installed but fails to load (a missing libusb, a CUDA mismatch) fails in
    the plugin's factory, which :meth:`Registry.create` reports as a PluginUnavailableError. The
    reason names the pip extra.
    """

    def probe() -> Availability:
        for m in modules:
            try:
                found = m in sys.modules or importlib.util.find_spec(m) is not None
            except (ImportError, ValueError) as exc:  # a broken parent package, a bad __spec__
                found, why = False, f"{type(exc).__name__}: {exc}"
            else:
                why = "not installed"
            if not found:
                hint = f" (pip install 'gsg[{extra}]')" if extra else ""
                return Availability(False, f"cannot import {m}: {why}{hint}")
        return Availability(True)

    return probe


@dataclass(frozen=True)
class PluginSpec:
    """A registration: what a plugin is and how to build it."""

    name: str
    """Unique name within its kind; what ``type:`` selects in a config."""
    kind: str
    """One of source, detector, segmenter, embedder, renderer, llm."""
    config_cls: type
    """Dataclass of the plugin's options (all fields need defaults or are required keys)."""
    factory: Callable[[Any], Any]
    """Builds the component from an instance of ``config_cls``."""
    description: str
    """One line for ``gsg plugins``."""
    available: Callable[[], Availability] = always_available
    """Probe: can this plugin run here, and if not, why."""


@dataclass(frozen=True)
class LoadedSpec:
    spec: PluginSpec
    entry_point: str
    distribution: str


@dataclass(frozen=True)
class BrokenEntryPoint:
    entry_point: str
    distribution: str
    error: str


def _validate_spec(spec: Any, kind: str, where: str) -> PluginSpec:
    if not isinstance(spec, PluginSpec):
        raise PluginLoadError(f"{where}: returned {type(spec).__name__}, expected PluginSpec")
    if spec.kind != kind:
        raise PluginLoadError(
            f"{where}: spec '{spec.name}' has kind '{spec.kind}', expected '{kind}'"
        )
    if not spec.name or not isinstance(spec.name, str) or not spec.name.replace("_", "").isalnum():
        raise PluginLoadError(f"{where}: bad plugin name {spec.name!r} (letters, digits, _)")
    if not dataclasses.is_dataclass(spec.config_cls):
        raise PluginLoadError(f"{where}: spec '{spec.name}': config_cls must be a dataclass")
    if not callable(spec.factory) or not callable(spec.available):
        raise PluginLoadError(
            f"{where}: spec '{spec.name}': factory and available must be callable"
        )
    if not spec.description:
        raise PluginLoadError(f"{where}: spec '{spec.name}': description is empty")
    return spec


class Registry:
    """All plugins found, by kind and name."""

    def __init__(self) -> None:
        self.pm = pluggy.PluginManager("gsg")
        self.pm.add_hookspecs(hookspecs)
        self._specs: dict[str, dict[str, LoadedSpec]] = {k: {} for k in KINDS}
        self.broken: list[BrokenEntryPoint] = []

    # -- loading -----------------------------------------------------------------------------
    @classmethod
    def load(cls, entry_points: Iterable[md.EntryPoint] | None = None) -> Registry:
        """Load every entry point of group ``gsg``.

        A built-in entry point that fails, a duplicate name, or a bad spec raises PluginLoadError.
        A third-party entry point that fails to import is recorded in ``broken`` and logged as a
        warning; it only becomes an error if a run selects a name that is then missing.
        """
        reg = cls()
        eps = list(
            md.entry_points(group=ENTRY_POINT_GROUP) if entry_points is None else entry_points
        )
        for ep in sorted(eps, key=lambda e: (e.dist.name if e.dist else "", e.name)):
            dist = ep.dist.name if ep.dist is not None else "?"
            where = f"entry point '{ep.name} = {ep.value}' (distribution {dist})"
            try:
                module = ep.load()
            except Exception as exc:
                msg = f"{type(exc).__name__}: {exc}"
                if dist == BUILTIN_DISTRIBUTION:
                    raise PluginLoadError(f"{where} failed to import: {msg}") from exc
                log.warning("plugin %s failed to import and is skipped: %s", where, msg)
                log.debug("%s", traceback.format_exc())
                reg.broken.append(BrokenEntryPoint(ep.name, dist, msg))
                continue
            reg.register_module(module, ep.name, dist)
        try:
            reg.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            raise PluginLoadError(f"plugin {exc.plugin!r}: {exc}") from exc
        return reg

    def register_module(self, module: Any, entry_point: str, dist: str) -> None:
        """Register one plugin module (or object) and collect the specs it returns."""
        where = f"entry point '{entry_point}' (distribution {dist})"
        if self.pm.is_registered(module):
            return
        try:
            self.pm.register(module, name=f"{dist}:{entry_point}")
        except (pluggy.PluginValidationError, ValueError) as exc:
            raise PluginLoadError(f"{where}: {exc}") from exc
        others = [p for p in self.pm.get_plugins() if p is not module]
        for kind, hook_name in hookspecs.REGISTRATION_HOOKS.items():
            caller = self.pm.subset_hook_caller(hook_name, remove_plugins=others)
            try:
                results = caller()
            except Exception as exc:
                raise PluginLoadError(
                    f"{where}: {hook_name} raised {type(exc).__name__}: {exc}"
                ) from exc
            for specs in results:
                for spec in specs or []:
                    spec = _validate_spec(spec, kind, f"{where} {hook_name}")
                    if spec.name in self._specs[kind]:
                        prev = self._specs[kind][spec.name]
                        raise PluginLoadError(
                            f"duplicate {kind} plugin '{spec.name}': registered by {where} and by "
                            f"entry point '{prev.entry_point}' (distribution {prev.distribution})"
                        )
                    self._specs[kind][spec.name] = LoadedSpec(spec, entry_point, dist)

    # -- lookup ------------------------------------------------------------------------------
    def all(self) -> list[LoadedSpec]:
        return [ls for k in KINDS for _, ls in sorted(self._specs[k].items())]

    def names(self, kind: str) -> list[str]:
        return sorted(self._specs[kind])

    def get(self, kind: str, name: str, *, where: str = "") -> PluginSpec:
        """The spec of ``kind`` called ``name``; ConfigError listing the known names otherwise."""
        if kind not in self._specs:
            raise ConfigError(f"unknown plugin kind '{kind}'; kinds: {', '.join(KINDS)}")
        if name not in self._specs[kind]:
            loc = f"{where}: " if where else ""
            msg = f"{loc}unknown {kind} plugin '{name}'; known: {', '.join(self.names(kind)) or '(none)'}"
            if self.broken:
                failed = "; ".join(
                    f"{b.entry_point} ({b.distribution}): {b.error}" for b in self.broken
                )
                raise PluginLoadError(f"{msg}. Entry points that failed to load: {failed}")
            raise ConfigError(msg)
        return self._specs[kind][name].spec

    def create(self, kind: str, name: str, config: Any) -> Any:
        """Build the component of ``kind`` called ``name`` from ``config`` (its config dataclass).

        PluginUnavailableError with the probe's reason if it cannot run here, or when the factory
        raises ImportError (a library that is installed but does not load). PluginLoadError
        naming the plugin, its entry point and the missing members when the product is not a
        component of its kind (:func:`missing_members` of :func:`kind_protocol`).
        """
        spec = self.get(kind, name)
        avail = spec.available()
        if not avail.ok:
            raise PluginUnavailableError(
                f"{kind} plugin '{name}' is not available here: {avail.reason}"
            )
        try:
            product = spec.factory(config)
        except ImportError as exc:
            raise PluginUnavailableError(
                f"{kind} plugin '{name}' is not available here: {type(exc).__name__}: {exc}"
            ) from exc
        protocol = kind_protocol(kind)
        missing = missing_members(product, protocol)
        if missing:
            ls = self._specs[kind][name]
            raise PluginLoadError(
                f"{kind} plugin '{name}' (entry point '{ls.entry_point}', distribution "
                f"{ls.distribution}): the {type(product).__name__} its factory returned is not a "
                f"{protocol.__module__}.{protocol.__name__}: missing {', '.join(missing)}"
            )
        return product

    def hook(self):
        """The pluggy hook relay, for the run-phase hooks (``registry.hook().gsg_frame_done(...)``)."""
        return self.pm.hook

    @contextmanager
    def listening(self, *listeners: Any) -> Iterator[None]:
        """Register objects with ``@hookimpl`` methods (a viewer, a server) for the run-phase hooks
        while the block runs; unregistered afterwards, also on error."""
        names = []
        try:
            for obj in listeners:
                name = f"listener:{id(obj)}"
                self.pm.register(obj, name=name)
                names.append(name)
            yield
        finally:
            for name in names:
                self.pm.unregister(name=name)


def kind_protocol(kind: str) -> type:
    """The Protocol a factory of ``kind`` must return (gsg_core.interfaces, gsg_core.rendering)."""
    from gsg_core import interfaces, rendering

    return {
        "source": interfaces.FrameSource,
        "detector": interfaces.Detector,
        "segmenter": interfaces.Segmenter,
        "embedder": interfaces.Embedder,
        "renderer": rendering.Renderer,
        "llm": interfaces.LLMClassifier,
        "viewer": interfaces.Viewer,
    }[kind]


def protocol_members(protocol: type) -> dict[str, bool]:
    """What ``protocol`` asks for: member name -> True for a method, False for an attribute or a
    property. Members are the annotations and the functions written in the bodies of the
    protocol and its protocol bases (not what ``typing.Protocol`` adds)."""
    members: dict[str, bool] = {}
    for cls in reversed(protocol.__mro__):
        if cls is object or cls.__module__ == "typing":
            continue
        for attr in inspect.get_annotations(cls):
            members[attr] = False
        for attr, value in vars(cls).items():
            fn = value.fget if isinstance(value, property) else value
            if inspect.isfunction(fn) and fn.__qualname__.startswith(f"{cls.__qualname__}."):
                members[attr] = not isinstance(value, property)
    return members


def missing_members(obj: Any, protocol: type) -> list[str]:
    """The members of ``protocol`` that ``obj`` lacks, as "method x" / "attribute y" (sorted).

    Looked up without calling properties; special methods (``__len__``) on the type, where
    Python looks for them; methods must be callable."""
    missing = []
    for attr, is_method in sorted(protocol_members(protocol).items()):
        special = attr.startswith("__") and attr.endswith("__")
        owner = type(obj) if special else obj
        try:
            inspect.getattr_static(owner, attr)
            present = True
        except AttributeError:  # an object that makes its attributes in __getattr__
            present = not special and hasattr(obj, attr)
        if present and is_method:
            present = callable(getattr(owner, attr, None))
        if not present:
            missing.append(f"{'method' if is_method else 'attribute'} {attr}")
    return missing


_default: Registry | None = None


def default_registry() -> Registry:
    """The registry of the installed entry points, loaded once per process."""
    global _default
    if _default is None:
        _default = Registry.load()
    return _default
