"""The ``synthetic`` source: procedural furnished rooms, ray cast exactly, with ground truth.

The modules of this package: ``source`` (the plugin: frames, poses, ground truth), ``layout``
(rooms and furniture placement), ``objects`` (shapes), ``raycast`` (exact ray casting),
``textures`` (procedural textures, numba kernels), ``trajectory`` (camera paths, drift),
``edits`` (scripted changes), ``points`` (ground-truth semantic points). Only ``source`` is
imported when the registry loads; the heavy modules load when frames are made.
"""

from __future__ import annotations

from gsg_core.registry import PluginSpec
from gsg_plugins.sources.synthetic.source import SyntheticConfig, SyntheticSource

__all__ = ["SyntheticConfig", "SyntheticSource", "PLUGIN_SPECS"]
PLUGIN_SPECS = [
    PluginSpec(
        "synthetic",
        "source",
        SyntheticConfig,
        SyntheticSource,
        "procedural furnished rooms (exact ray casting) with ground truth and scripted changes",
    ),
]
