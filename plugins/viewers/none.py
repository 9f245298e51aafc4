"""``none``: the default viewer, which shows nothing (a run needs no viewer)."""

from __future__ import annotations

from dataclasses import dataclass

from gsg_core.registry import PluginSpec


@dataclass
class NoViewerConfig:
    """The ``none`` viewer has no options."""


class NoViewer:
    """Implements no hook; closing it does nothing."""

    def __init__(self, cfg: NoViewerConfig) -> None:
        self.cfg = cfg

    def close(self) -> None:
        return None


PLUGIN_SPECS = [PluginSpec("none", "viewer", NoViewerConfig, NoViewer, "no viewer (the default)")]
