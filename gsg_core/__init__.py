"""gsg: dynamic 3D Gaussian scene graphs from posed RGB-D streams."""

import pluggy

__version__ = "0.1.0"

hookimpl = pluggy.HookimplMarker("gsg")
"""Decorator for plugin hook implementations (see gsg_core.hookspecs)."""

__all__ = ["hookimpl", "__version__"]
