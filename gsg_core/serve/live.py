"""The listener that serves the map a run is building (``gsg run --serve``, ``gsg update --serve``).

Its ``@hookimpl`` methods run in the run's thread and only hand work on: a snapshot goes to an
indexer thread that builds its :class:`~gsg_core.serve.view.MapView` and publishes it (the newest
snapshot wins; one that arrives while a build runs replaces the waiting one), so mapping never
waits for the server. After the final save the saved map is read back and served, so categories
and the scene graph are the final ones. A hook never raises: the server must not fail the run.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import os
import threading
import time
from typing import Any

from gsg_core import hookimpl
from gsg_core.serve.events import EventBroadcaster
from gsg_core.serve.service import MapService
from gsg_core.serve.store import RunStatus
from gsg_core.serve.view import view_from_snapshot
from gsg_core.snapshot import MapSnapshot

log = logging.getLogger(__name__)


def use_threadsafe_numba() -> bool:
    """Choose a numba threading layer whose parallel kernels may run in two threads at once (the
    run's mapping kernels and the server's renders): tbb, else omp (GNU OpenMP, its workers
    sleeping between parallel regions: ``OMP_WAIT_POLICY=PASSIVE`` unless set). Works only
    before any parallel kernel ran in the process; an explicit ``NUMBA_THREADING_LAYER`` is kept.
    True when the layer in force is thread-safe (or numba is not installed)."""
    if importlib.util.find_spec("numba") is None:
        return True
    import numba

    try:
        return numba.threading_layer() in ("tbb", "omp")  # a pool is running: it stays
    except ValueError:
        pass
    if os.environ.get("NUMBA_THREADING_LAYER"):
        return numba.config.THREADING_LAYER in ("tbb", "omp", "threadsafe")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # read when libgomp loads
    for layer in ("tbb", "omp"):
        try:
            importlib.import_module(f"numba.np.ufunc.{layer}pool")
        except ImportError:
            continue
        numba.config.THREADING_LAYER = layer
        return True
    log.warning("serve: numba has neither its tbb nor its omp threading layer here (install "
                "libgomp1 or 'pip install tbb'): renders wait until the run has finished")  # fmt: skip
    return False


class LiveListener:
    """Run-phase hooks -> the service's store and the event broadcaster."""

    def __init__(self, service: MapService, events: EventBroadcaster) -> None:
        self.service = service
        self.store = service.store
        self.events = events
        self._cond = threading.Condition()
        self._pending: tuple[int, MapSnapshot] | None = None
        self._stop = False
        self._thread: threading.Thread | None = None

    # -- hooks ---------------------------------------------------------------------------------
    @hookimpl
    def gsg_run_started(self, command: str) -> None:
        self.store.set_status(RunStatus("mapping", command, None, time.time()))
        self.events.publish("run_started", {"command": command})

    @hookimpl
    def gsg_frame_done(self, frame_index: int, n_gaussians: int, n_objects: int, timestamp: float,
                       pose: Any, camera: Any) -> None:  # fmt: skip
        try:
            self.store.add_frame(frame_index, pose, camera)
            st = self.store.status()
            self.store.set_status(RunStatus(st.phase, st.command, int(frame_index), st.started))
            cam = {k: getattr(camera, k) for k in ("width", "height", "fx", "fy", "cx", "cy")}
            self.events.publish("frame", {
                "frame_index": frame_index, "n_gaussians": n_gaussians, "n_objects": n_objects,
                "timestamp": timestamp, "pose": pose, "camera": cam})  # fmt: skip
        except Exception as exc:  # never fail the run
            log.warning("serve: frame %s not recorded: %s", frame_index, exc)

    @hookimpl
    def gsg_map_snapshot(self, snapshot: MapSnapshot) -> None:
        version = self.store.next_version()
        with self._cond:
            self._pending = (version, snapshot)
            if self._thread is None and not self._stop:
                self._thread = threading.Thread(target=self._index, name="gsg-serve-index",
                                                daemon=True)  # fmt: skip
                self._thread.start()
            self._cond.notify()

    @hookimpl
    def gsg_map_saved(self, path: str, final: bool) -> None:
        data: dict[str, Any] = {"final": bool(final), "last_frame": self.store.status().last_frame}
        if final:
            try:
                data["version"] = self.service.load_saved(path).version
            except Exception as exc:  # keep serving the last snapshot
                log.warning("serve: the saved map could not be read back, the last snapshot stays "
                            "served: %s", exc)  # fmt: skip
        self.events.publish("map_saved", data)

    @hookimpl
    def gsg_change_event(self, event: dict) -> None:
        self.events.publish("change", event)

    @hookimpl
    def gsg_run_finished(self, ok: bool) -> None:
        st = self.store.status()
        self.store.set_status(RunStatus("finished" if ok else "failed", st.command,
                                        st.last_frame, st.started))  # fmt: skip
        self.events.publish("run_finished", {"ok": bool(ok)})
        self.close()

    # -- the indexer ---------------------------------------------------------------------------
    def close(self, timeout: float = 30.0) -> None:
        """Stop the indexer once it has published what is waiting (bounded by ``timeout`` s)."""
        with self._cond:
            self._stop = True
            self._cond.notify()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    def _index(self) -> None:
        graph_cfg = self.service.query_config.graph
        while True:
            with self._cond:
                while self._pending is None and not self._stop:
                    self._cond.wait()
                if self._pending is None:
                    return
                (version, snap), self._pending = self._pending, None
            try:
                t0 = time.perf_counter()
                self.store.publish(view_from_snapshot(snap, version, graph_cfg))
                log.debug("serve: view %d of frame %d built in %.3f s", version,
                          snap.frame_index, time.perf_counter() - t0)  # fmt: skip
            except Exception as exc:
                log.warning("serve: the map after frame %d could not be indexed: %s",
                            snap.frame_index, exc)  # fmt: skip
