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


@hookspec
def gsg_register_viewers() -> list:
    """Viewers and loggers fed by the run-phase hooks below (e.g. a rerun recording).

    :returns: a list of ``PluginSpec(kind="viewer")``; the factory returns a
        :class:`gsg_core.interfaces.Viewer`, an object whose ``@hookimpl`` methods implement any of
        the run-phase hooks; the run loop registers it for the length of a run.
    """


# --- Phase 2: a run (called by the run loop, gsg_core.run; all optional) -------------------------
# An implementation may take any subset of a hook's arguments (pluggy passes those it names).


@hookspec
def gsg_run_started(command: str, out: str) -> None:
    """Called once before the first frame.

    :param command: ``"run"`` or ``"update"``
    :param out: the map folder the run writes
    """


@hookspec
def gsg_frame_done(
    frame_index: int,
    n_gaussians: int,
    n_objects: int,
    timestamp: float,
    pose: object,
    rgb: object,
    depth: object,
    camera: object,
) -> None:
    """Called after each mapped frame, e.g. for a live viewer or a logger.

    :param frame_index: index of the frame just mapped
    :param n_gaussians: size of the map afterwards
    :param n_objects: number of objects afterwards
    :param timestamp: the frame's time, seconds
    :param pose: [4,4] float64 numpy camera-to-world pose the frame was mapped with
    :param rgb: [H,W,3] uint8 numpy colour image
    :param depth: [H,W] float32 numpy depth, metres (0 = invalid)
    :param camera: the frame's :class:`gsg_core.types.Camera`
    """


@hookspec
def gsg_map_snapshot(snapshot: object) -> None:
    """Called after each mapped frame with the map as it stands, when some plugin implements it
    (making the snapshot costs a copy of the object table).

    :param snapshot: a :class:`gsg_core.snapshot.MapSnapshot` (immutable: safe to keep and to
        read from another thread)
    """


@hookspec
def gsg_map_saved(path: str, final: bool) -> None:
    """Called after each save of the map (a checkpoint, or the final save).

    :param path: the map folder
    :param final: True for the save at the end of the run
    """


@hookspec
def gsg_change_event(event: dict) -> None:
    """Called for every change event the run writes to changes.jsonl (after the final save).

    :param event: the event as written (type, object_id, label, center, frame, timestamp, ...)
    """


@hookspec
def gsg_run_finished(out: str, ok: bool) -> None:
    """Called once when the run ends, also when it fails.

    :param out: the map folder
    :param ok: whether the run finished and saved its map
    """


REGISTRATION_HOOKS = {
    "source": "gsg_register_sources",
    "detector": "gsg_register_detectors",
    "segmenter": "gsg_register_segmenters",
    "embedder": "gsg_register_embedders",
    "renderer": "gsg_register_renderers",
    "llm": "gsg_register_llms",
    "viewer": "gsg_register_viewers",
}
"""Plugin kind -> the hook that registers it."""
