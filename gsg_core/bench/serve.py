"""``gsg bench serve``: the map server under load while a run maps in the same process.

A ``gsg run --serve`` in one process: the built-in synthetic scene is mapped in a thread with the
live listener, uvicorn serves the map from another. Once the first frame is served, a second
process (so that the clients' own Python does not share the server's interpreter) runs
``clients`` concurrent HTTP clients for ``seconds``: each loops over requests, a query
(``GET /query``, hierarchical and semantic in turn) or, with probability ``render_share``, a
render (``GET /render?frame=K``, K a frame already mapped, colour / objects / depth in turn;
the server keeps recent pictures, so a render asked for again of the same map version is a cache
hit: ``renders_not_cached`` has the ones actually rendered).
Reported: requests per second, p50 / p99 / max latency and errors, for queries and renders
apart; the server's own share of each (``Server-Timing``: from the request reaching the app to its
response headers, so the rest is the network, queues and waiting for the CPU); how many map
versions the answers came from, and the frames the run mapped meanwhile.
"""

from __future__ import annotations

import asyncio
import logging
import random
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

TARGETS = {"errors": 0, "query_p99_ms": 50.0}
QUERIES = (("the laptop on the desk", "hierarchical"), ("a plant", "semantic"),
           ("the pillow on the sofa", "hierarchical"), ("the sofa", "semantic"),
           ("the book on the table", "hierarchical"), ("a lamp", "semantic"))  # fmt: skip
RENDER_MODES = ("color", "objects", "depth")


# ---------------------------------------------------------------------------------------------
# the clients (run in their own process)


async def _client(i: int, base: str, deadline: float, render_share: float, seed: int,
                  samples: list, latest: list[int]) -> None:  # fmt: skip
    import httpx

    rng = random.Random(seed + i)
    n = 0
    async with httpx.AsyncClient(base_url=base, timeout=30) as c:
        while time.monotonic() < deadline:
            render = rng.random() < render_share
            if render:
                path = "/render"
                params = {"frame": rng.randint(0, latest[0]),
                          "mode": RENDER_MODES[n % len(RENDER_MODES)]}  # fmt: skip
            else:
                q, mode = QUERIES[n % len(QUERIES)]
                path, params = "/query", {"q": q, "mode": mode, "k": 3}
            n += 1
            t0 = time.perf_counter()
            try:
                r = await c.get(path, params=params)
                status, frame = r.status_code, r.headers.get("x-map-frame", "")
                version = r.headers.get("x-map-version", "")
                timing = r.headers.get("server-timing", "")
                cached = r.headers.get("x-render-cache") == "hit"
                error = "" if status == 200 else r.text[:200]
            except httpx.HTTPError as exc:
                status, frame, version, error = 0, "", "", f"{type(exc).__name__}: {exc}"
                timing, cached = "", False
            dt = time.perf_counter() - t0
            if frame.isdigit():
                latest[0] = max(latest[0], int(frame))
            server_s = float(timing.split("dur=")[1]) / 1000 if "dur=" in timing else float("nan")
            kind = ("render_cached" if cached else "render") if render else "query"
            samples.append((kind, dt, status, version, error, server_s))


async def _load(base: str, clients: int, seconds: float, render_share: float, seed: int,
                first_frame: int) -> list:  # fmt: skip
    samples: list = []
    latest = [first_frame]
    deadline = time.monotonic() + seconds
    await asyncio.gather(*(_client(i, base, deadline, render_share, seed, samples, latest)
                           for i in range(clients)))  # fmt: skip
    return samples


def client_process(base: str, clients: int, seconds: float, render_share: float, seed: int,
                   first_frame: int, conn: Any) -> None:  # fmt: skip
    """Entry point of the client process: the samples go back through ``conn``."""
    try:
        conn.send(("ok", asyncio.run(_load(base, clients, seconds, render_share, seed,
                                           first_frame))))  # fmt: skip
    except BaseException as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


# ---------------------------------------------------------------------------------------------
# the numbers


def latency_stats(samples: list, seconds: float) -> dict[str, Any]:
    """Count, requests per second, p50 / p99 / max latency (ms) and errors of ``samples``."""
    import numpy as np

    ms = np.array([s[1] for s in samples], dtype=np.float64) * 1000.0
    app = np.array([s[5] for s in samples], dtype=np.float64) * 1000.0
    app = app[np.isfinite(app)]
    errors = [s for s in samples if s[2] != 200]

    def pct(a: np.ndarray, q: float) -> float | None:
        return float(np.percentile(a, q)) if len(a) else None

    return {
        "requests": len(samples), "requests_per_s": len(samples) / seconds if seconds else None,
        "p50_ms": pct(ms, 50), "p99_ms": pct(ms, 99), "max_ms": pct(ms, 100),
        "server_p50_ms": pct(app, 50), "server_p99_ms": pct(app, 99),
        "errors": len(errors),
        "error_examples": sorted({f"{s[2]} {s[4]}" for s in errors})[:5],
    }  # fmt: skip


def bench_serve(*, frames: int = 20, width: int = 320, height: int = 240, clients: int = 8,
                seconds: float = 10.0, render_share: float = 0.25, preset: str = "medium",
                seed: int = 0, extra: list[str] | None = None,
                out_dir: str | Path | None = None) -> dict[str, Any]:  # fmt: skip
    """Map the synthetic scene with a live server and load it (see the module docstring)."""
    import multiprocessing as mp

    from gsg_core.config import load_run_config
    from gsg_core.run import run_mapping
    from gsg_core.serve.server import live_map_server

    overrides = [f"source.preset={preset}", f"source.frames={frames}", f"source.width={width}",
                 f"source.height={height}", "mapping.final_iterations=10", *(extra or [])]  # fmt: skip
    config = load_run_config(None, overrides)
    tmp = None if out_dir is not None else tempfile.TemporaryDirectory(prefix="gsg-bench-serve-")
    out = Path(out_dir if out_dir is not None else tmp.name) / "map"  # type: ignore[union-attr]
    server = live_map_server(config, host="127.0.0.1", port=0, token=None).start()
    store = server.service.store
    failure: list[BaseException] = []
    result: dict[str, Any] = {}

    def mapping() -> None:
        try:
            result["run"] = run_mapping(config, out, listeners=(server.listener,))
        except BaseException as exc:  # reported below
            failure.append(exc)

    run = threading.Thread(target=mapping, name="gsg-bench-serve-run")
    t_run = time.perf_counter()
    run.start()
    try:
        first = store.wait_for(1, timeout=900)
        if first is None or failure:
            raise RuntimeError(f"the run served no map: {failure[0] if failure else 'timeout'}")
        frame0 = store.status().last_frame or 0
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=client_process, args=(server.url.rstrip("/"), clients, seconds,
                                                        render_share, seed, frame0, child))  # fmt: skip
        t0 = time.perf_counter()
        proc.start()
        if not parent.poll(seconds + 300):
            proc.kill()
            raise RuntimeError("the client process sent no samples")
        kind, samples = parent.recv()
        proc.join(30)
        load_s = time.perf_counter() - t0
        if kind != "ok":
            raise RuntimeError(f"the client process failed: {samples}")
        mapping_at_end = run.is_alive()
        frame1 = store.status().last_frame or 0
        run.join(1800)
    finally:
        server.stop()
        if tmp is not None:
            tmp.cleanup()
    if failure:
        raise failure[0]
    res = result["run"]
    queries = [s for s in samples if s[0] == "query"]
    renders = [s for s in samples if s[0].startswith("render")]
    rendered = [s for s in samples if s[0] == "render"]
    all_stats = latency_stats(samples, seconds)
    q_stats = latency_stats(queries, seconds)
    return {
        "clients": clients, "seconds": seconds, "render_share": render_share,
        "scene": {"preset": preset, "frames": frames, "width": width, "height": height},
        "all": all_stats, "queries": q_stats, "renders": latency_stats(renders, seconds),
        "renders_not_cached": latency_stats(rendered, seconds),
        "renders_while_mapping": server.service.render_while_mapping,
        "map_versions_seen": len({s[3] for s in samples if s[3]}),
        "frames_mapped_during_load": frame1 - frame0, "mapping_until_the_end": mapping_at_end,
        "load_wall_s": load_s, "run_seconds_per_frame": res.seconds_per_frame,
        "run_wall_s": time.perf_counter() - t_run, "n_gaussians": res.n_gaussians,
        "n_objects": res.n_objects,
        "targets": {**TARGETS, "met": all_stats["errors"] == TARGETS["errors"] and (
            q_stats["p99_ms"] is not None and q_stats["p99_ms"] <= TARGETS["query_p99_ms"])},
    }  # fmt: skip
