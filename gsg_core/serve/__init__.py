"""``gsg serve``: a saved map, or the map a run is building, served over HTTP to robots and people.

The parts, each in its own module:

- :mod:`.view`: :class:`~.view.MapView`, one consistent state of the map with everything a
  request reads (objects.json records, node-link graph, query map), built from a saved map or a
  run's :class:`~gsg_core.snapshot.MapSnapshot`;
- :mod:`.store`: :class:`~.store.MapStore`, the current view (swapped atomically) and the poses of
  the frames seen;
- :mod:`.events`: the broadcaster behind ``GET /events`` (Server-Sent Events);
- :mod:`.live`: the run-phase listener that feeds both from a running ``gsg run`` / ``gsg update``;
- :mod:`.service`: queries and renders on the current view (the components, built once);
- :mod:`.guard`, :mod:`.app`, :mod:`.server`: the HTTP side (FastAPI on uvicorn, the ``serve``
  extra), imported only when a server starts.
"""

from __future__ import annotations

import importlib.util

from gsg_core.errors import ConfigError

INSTALL_HINT = "pip install 'gsg[serve]'"
"""How to install what serving needs."""


def require_serve_extra(what: str = "serving the map") -> None:
    """ConfigError (exit 2) saying how to install FastAPI and uvicorn when either is missing."""
    missing = [m for m in ("fastapi", "uvicorn") if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(f"{what} needs {' and '.join(missing)} (the 'serve' extra): "
                          f"{INSTALL_HINT}")  # fmt: skip
