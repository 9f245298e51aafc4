"""Every hook of gsg, grouped by phase. Plugins implement them with ``@gsg_core.hookimpl``.

A plugin module is found through the ``gsg`` entry-point group (pyproject.toml), exactly as the
built-in plugins are. Each registration hook returns a list of :class:`gsg_core.registry.PluginSpec`
whose ``kind`` must match the hook. Hooks are called with keyword arguments only.
"""

from __future__ import annotations

import pluggy

hookspec = pluggy.HookspecMarker("gsg")

# --- Phase 1: registration (called once when the registry loads) -----------------------------


@hookspec
def gsg_register_sources() -> list:
    """Frame sources (datasets, recordings, cameras, the synthetic generator).

    :returns: a list of ``PluginSpec(kind="source")``; the factory takes the config dataclass
        and returns a :class:`gsg_core.interfaces.FrameSource`.
    """


@hookspec
def gsg_register_detectors() -> list:
    """Object detectors (boxes + labels; masks where the detector has them).

    :returns: a list of ``PluginSpec(kind="detector")``; the factory returns a
        :class:`gsg_core.interfaces.Detector`.
    """


@hookspec
def gsg_register_segmenters() -> list:
    """Segmenters that turn detection boxes into masks.

    :returns: a list of ``PluginSpec(kind="segmenter")``; the factory returns a
        :class:`gsg_core.interfaces.Segmenter`.
    """


@hookspec
def gsg_register_embedders() -> list:
    """Embedders of detections (image features) and text (query and class features).

    :returns: a list of ``PluginSpec(kind="embedder")``; the factory returns a
        :class:`gsg_core.interfaces.Embedder`.
    """


@hookspec
def gsg_register_renderers() -> list:
    """Differentiable Gaussian renderers (the contract is in :mod:`gsg_core.rendering`).

    :returns: a list of ``PluginSpec(kind="renderer")``; the factory returns a
        :class:`gsg_core.rendering.Renderer`.
    """


@hookspec
def gsg_register_llms() -> list:
    """LLM classifiers that assign object categories and answer queries.

    :returns: a list of ``PluginSpec(kind="llm")``; the factory returns a
        :class:`gsg_core.interfaces.LLMClassifier`.
    """


# --- Phase 2: a run (called by the mapping loop; all optional) -----------------------------------


@hookspec
def gsg_frame_done(frame_index: int, n_gaussians: int, n_objects: int) -> None:
    """Called after each mapped frame, e.g. for a live viewer or a logger.

    :param frame_index: index of the frame just mapped
    :param n_gaussians: size of the map afterwards
    :param n_objects: number of objects afterwards
    """


@hookspec
def gsg_change_event(event: dict) -> None:
    """Called for every change event the update loop writes to changes.jsonl.

    :param event: the event as written (type, object_id, label, center, frame, timestamp, ...)
    """


REGISTRATION_HOOKS = {
    "source": "gsg_register_sources",
    "detector": "gsg_register_detectors",
    "segmenter": "gsg_register_segmenters",
    "embedder": "gsg_register_embedders",
    "renderer": "gsg_register_renderers",
    "llm": "gsg_register_llms",
}
"""Plugin kind -> the hook that registers it."""
