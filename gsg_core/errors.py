"""Typed errors. Every error a user can cause derives from :class:`GsgError`.

The CLI turns a ``GsgError`` into a one-line message (exit 2 for :class:`ConfigError`, 1 for the
rest); anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class GsgError(Exception):
    """Base class of every error gsg raises on purpose."""


class ConfigError(GsgError):
    """A run config is wrong: unknown key, wrong type, missing value, unknown plugin, bad YAML."""


class PluginLoadError(GsgError):
    """A plugin could not be imported or registered, or built a component that lacks the methods
    of its kind's Protocol (names the plugin, the entry point and the cause)."""


class PluginUnavailableError(GsgError):
    """A selected plugin exists but cannot run here (missing extra, no CUDA, no device)."""


class ShapeError(GsgError, ValueError):
    """An array or tensor has the wrong shape, dtype or non-finite values."""


class SourceError(GsgError):
    """A frame source cannot deliver a frame: missing file, unreadable image, bad pose."""


class ModelError(GsgError):
    """A model file is missing or has the wrong signature."""


class MapFormatError(GsgError):
    """A saved map is missing files, has the wrong version, or inconsistent shapes."""


class LLMError(GsgError):
    """An LLM server failed or replied with something that does not validate."""
