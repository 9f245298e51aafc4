"""gsg serve: every endpoint over real HTTP (uvicorn in a thread, an httpx client) on a map the
test builds, the error cases, the token, and the events of a real ``gsg run --serve``."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

from gsg_core.cli.main import main  # noqa: E402
from gsg_core.codebook import instance_feature  # noqa: E402
from gsg_core.config import load_run_config  # noqa: E402
from gsg_core.errors import ConfigError  # noqa: E402
from gsg_core.graph.scene_graph import object_ids  # noqa: E402
from gsg_core.io.map_render import map_config  # noqa: E402
from gsg_core.pipeline import build_one  # noqa: E402
from gsg_core.run import run_mapping  # noqa: E402
from gsg_core.serve.events import EventBroadcaster  # noqa: E402
from gsg_core.serve.server import (  # noqa: E402
    check_bind,
    live_map_server,
    saved_map_server,
)

REPO = Path(__file__).resolve().parents[1]
TINY = ["source.width=64", "source.height=48", "source.frames=3", "mapping.final_iterations=2"]
TOKEN = "s3cret-token-for-tests"
QUERY = "the laptop on the desk"
ERROR_KEYS = {"error", "status"}


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("serve") / "map"
    run_mapping(load_run_config(None, TINY), out)
    return out


@pytest.fixture(scope="module")
def server(tiny_map):
    srv = saved_map_server(str(tiny_map), None, [], host="127.0.0.1", port=0, token=None).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


@pytest.fixture
def gsg(capsys):
    """The CLI in this process: (exit code, stdout, stderr)."""

    def call(*argv):
        rc = main([str(a) for a in argv])
        out = capsys.readouterr()
        return rc, out.out, out.err

    return call


def png(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, "not a PNG"
    return img[..., ::-1]


def read_png(path: Path) -> np.ndarray:
    return png(path.read_bytes())


def no_seconds(d: dict) -> dict:
    return {k: v for k, v in d.items() if k != "seconds"}


def assert_error(r, status: int, *words: str) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/json")
    body = r.json()
    assert ERROR_KEYS <= set(body) and body["status"] == status, body
    assert "Traceback" not in r.text
    for w in words:
        assert w in body["error"], body
    return body


# ---------------------------------------------------------------------------------------------
# the map's data


def test_objects_and_graph_are_the_saved_files(client, tiny_map):
    r = client.get("/objects")
    assert r.status_code == 200 and r.headers["x-map-frame"] == "saved"
    assert re.fullmatch(r"app;dur=\d+\.\d", r.headers["server-timing"])
    assert r.json() == json.loads((tiny_map / "objects.json").read_text())
    r = client.get("/graph")
    assert r.status_code == 200
    assert r.json() == json.loads((tiny_map / "scene_graph.json").read_text())


def test_health_describes_the_served_map(client, tiny_map):
    h = client.get("/health").json()
    manifest = json.loads((tiny_map / "manifest.json").read_text())
    assert h["status"] == "ok" and h["phase"] == "serving" and h["command"] is None
    assert h["map"]["saved"] is True and h["map"]["n_objects"] == manifest["n_objects"]
    assert h["map"]["n_gaussians"] == manifest["n_gaussians"]
    assert h["last_frame"] == manifest["frames_seen"] - 1


@pytest.mark.parametrize("mode,q,k", [("hierarchical", QUERY, 3), ("semantic", "a plant", 2),
                                      ("hierarchical", "the sofa", 100)])  # fmt: skip
def test_query_is_what_gsg_query_json_prints(client, tiny_map, gsg, mode, q, k):
    rc, out, err = gsg("query", tiny_map, q, "--mode", mode, "--top-k", k, "--json")
    assert rc == 0, err
    r = client.get("/query", params={"q": q, "mode": mode, "k": k})
    assert r.status_code == 200, r.text
    assert no_seconds(r.json()) == no_seconds(json.loads(out))


def test_query_defaults_and_hits_are_map_objects(client, tiny_map):
    d = client.get("/query", params={"q": QUERY}).json()
    assert d["mode"] == "hierarchical" and len(d["results"]) == 3
    top = d["results"][0]
    assert (top["label"], top["parent_label"]) == ("laptop", "desk")
    ids = {o["id"] for o in json.loads((tiny_map / "objects.json").read_text())}
    assert {h["id"] for h in d["results"]} <= ids


def test_llm_mode_through_config_overrides(tiny_map, gsg):
    sets = ["llm.type=mock", 'llm.choices={"the laptop": [4, 2]}']
    srv = saved_map_server(str(tiny_map), None, sets, host="127.0.0.1", port=0, token=None)
    srv.start()
    try:
        r = httpx.get(srv.url + "query", params={"q": "the laptop", "mode": "llm", "k": 5})
        rc, out, err = gsg("query", tiny_map, "the laptop", "--mode", "llm", "--top-k", 5,
                           "--json", *(a for s in sets for a in ("--set", s)))  # fmt: skip
        assert rc == 0, err
        assert r.status_code == 200 and no_seconds(r.json()) == no_seconds(json.loads(out))
        assert [h["id"] for h in r.json()["results"]] == [4, 2]
    finally:
        srv.stop()


# ---------------------------------------------------------------------------------------------
# renders


@pytest.mark.parametrize("mode", ["color", "objects", "depth"])
def test_render_frame_is_what_gsg_render_writes(client, tiny_map, gsg, tmp_path, mode):
    ref = tmp_path / "ref.png"
    rc, _, err = gsg("render", tiny_map, "--frame", 1, "--mode", mode, "--out", ref)
    assert rc == 0, err
    r = client.get("/render", params={"frame": 1, "mode": mode})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    again = client.get("/render", params={"frame": 1, "mode": mode})
    assert again.headers["x-render-cache"] == "hit" and again.content == r.content
    got = png(r.content)
    assert got.shape == (48, 64, 3)
    np.testing.assert_array_equal(got, read_png(ref))


def test_render_size_and_a_posted_pose(client, tiny_map):
    config = map_config(tiny_map, None, [])
    frame = build_one(config, "source").frame(2)
    frame_png = png(client.get("/render", params={"frame": 2, "mode": "objects"}).content)
    r = client.post("/render", json={"pose": frame.gt_pose.tolist(), "mode": "objects"})
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(png(r.content), frame_png)  # same pose, the map's camera
    big = png(client.get("/render", params={"frame": 2, "width": 128}).content)
    assert big.shape == (96, 128, 3)  # the aspect ratio is kept
    cam = frame.camera
    r = client.post("/render", json={"pose": frame.gt_pose.tolist(), "mode": "objects",
                                     "width": 64, "height": 48, "fx": cam.fx, "cx": cam.cx,
                                     "cy": cam.cy})  # fmt: skip
    np.testing.assert_array_equal(png(r.content), frame_png)  # fy defaults to fx (square)


def test_highlight_tints_exactly_the_objects_pixels(client, tiny_map):
    ids_img = png(client.get("/render", params={"frame": 1, "mode": "objects"}).content)
    colour = png(client.get("/render", params={"frame": 1, "mode": "color"}).content)
    # the object covering most pixels in the objects picture (codebook colours by id)
    objs = json.loads((tiny_map / "objects.json").read_text())
    palette = {o["id"]: np.round(instance_feature(np.array([o["id"]]))[0] * 255) for o in objs}
    areas = {i: int(np.all(ids_img == c, axis=-1).sum()) for i, c in palette.items()}
    oid = max(areas, key=areas.get)
    mask = np.all(ids_img == palette[oid], axis=-1)
    assert mask.sum() > 20
    lit = png(client.get("/render", params={"frame": 1, "highlight": oid}).content)
    dimmed = (colour.astype(np.float64) * 0.5).astype(np.uint8)
    changed = np.any(lit != dimmed, axis=-1)
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert changed[mask].mean() > 0.95  # the object's pixels are tinted
    assert not changed[~grown].any()  # nothing else is (the outline stays on its border)


# ---------------------------------------------------------------------------------------------
# errors


def test_bad_requests_get_json_errors(client):
    assert_error(client.get("/query", params={"q": "x", "mode": "fuzzy"}), 400, "mode", "fuzzy")
    assert_error(client.get("/query", params={"q": "x", "k": 101}), 400, "between 1 and 100")
    assert_error(client.get("/query", params={"q": "x", "k": 0}), 400, "k")
    assert_error(client.get("/query", params={"q": "x", "k": "many"}), 422, "query parameter k")
    assert_error(client.get("/query"), 400, "q is missing")
    assert_error(client.get("/query", params={"q": "x" * 1001}), 400, "1001 characters")
    assert_error(client.get("/query", params={"q": "x", "mode": "llm"}), 502, "cannot choose")
    assert_error(client.get("/render", params={"frame": 99}), 404, "no frame 99", "3 frames")
    assert_error(client.get("/render", params={"frame": -1}), 400, "frame")
    assert_error(client.get("/render"), 422, "query parameter frame")
    assert_error(client.get("/render", params={"frame": 0, "mode": "x"}), 400, "render mode")
    assert_error(client.get("/render", params={"frame": 0, "highlight": 999}), 404, "999")
    assert_error(client.get("/render", params={"frame": 0, "width": 5000}), 400, "5000x")
    assert_error(client.get("/nothing/here"), 404, "/nothing/here")
    assert_error(client.get("/static/../../etc/passwd"), 404)
    assert_error(client.get("/static/index.html"), 404, "index.html")
    assert_error(client.delete("/objects"), 405)


def test_bad_render_bodies(client):
    eye = np.eye(4).tolist()
    assert_error(client.post("/render", json={"pose": [[1, 2], [3, 4]]}), 400, "pose", "4x4")
    skew = [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    assert_error(client.post("/render", json={"pose": skew}), 400, "orthonormal")
    assert_error(client.post("/render", json={"pose": eye, "colour": 1}), 422, "colour")
    assert_error(client.post("/render", json={}), 422, "body field pose")
    assert_error(client.post("/render", content=b"{not json", headers={
        "content-type": "application/json"}), 422)  # fmt: skip
    assert_error(client.post("/render", json={"pose": eye, "fx": -3}), 400, "camera")


def test_bodies_over_the_cap_are_refused(client):
    big = json.dumps({"pose": np.eye(4).tolist(), "pad": "x" * 70_000}).encode()
    assert_error(client.post("/render", content=big, headers={
        "content-type": "application/json"}), 413, "65536")  # fmt: skip

    def chunks():  # no Content-Length: the cap counts the bytes as they come
        for _ in range(20):
            yield b" " * 8192

    assert_error(client.post("/render", content=chunks(), headers={
        "content-type": "application/json"}), 413)  # fmt: skip


def test_only_loopback_host_headers_without_a_token(client):
    assert_error(client.get("/health", headers={"host": "attacker.example:8765"}), 403, "loopback")
    assert client.get("/health", headers={"host": "localhost:1"}).status_code == 200


# ---------------------------------------------------------------------------------------------
# the token and the bind rule


def test_the_token_is_required_on_every_request(tiny_map, caplog):
    srv = saved_map_server(str(tiny_map), None, [], host="127.0.0.1", port=0, token=TOKEN).start()
    try:
        with httpx.Client(base_url=srv.url, timeout=60) as c:
            for path in ("/health", "/objects", "/", "/static/app.js", "/events", "/openapi.json"):
                assert_error(c.get(path), 401, "token")
            assert_error(c.get("/objects", headers={"authorization": "Bearer wrong-token!"}), 401)
            assert_error(c.get("/objects", params={"token": TOKEN[:-1]}), 401)
            caplog.set_level(logging.DEBUG)
            assert c.get("/objects", headers={"authorization": f"Bearer {TOKEN}"}).status_code == 200
            assert c.get("/query", params={"q": QUERY, "token": TOKEN}).status_code == 200
            page = c.get("/", params={"token": TOKEN}).text
            assets = re.findall(r'(?:src|href)="(static/[^"]+)"', page)
            assert len(assets) == 2 and all(a.endswith(f"?token={TOKEN}") for a in assets)
            assert all(c.get("/" + a).status_code == 200 for a in assets)
        server_log = "\n".join(r.getMessage() for r in caplog.records
                               if r.name.startswith(("gsg_core", "uvicorn")))  # fmt: skip
        assert "/query" in server_log and TOKEN not in server_log  # logged, token-free
    finally:
        srv.stop()


def test_binding_beyond_loopback_needs_a_token(tiny_map, gsg):
    with pytest.raises(ConfigError, match="--token"):
        check_bind("0.0.0.0", None)
    with pytest.raises(ConfigError, match="at least 8"):
        check_bind("0.0.0.0", "short")
    check_bind("0.0.0.0", TOKEN)
    check_bind("::1", None)
    rc, _, err = gsg("serve", tiny_map, "--host", "0.0.0.0")
    assert rc == 2 and "--token" in err
    rc, _, err = gsg("serve", tiny_map, "--port", 70000)
    assert rc == 2 and "--port" in err


def test_a_port_in_use_is_a_clear_error(tiny_map):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=f"cannot listen on 127.0.0.1:{port}"):
            saved_map_server(str(tiny_map), None, [], host="127.0.0.1", port=port, token=None)


def test_without_the_extra_serving_exits_2_with_the_install_line(tiny_map, gsg, monkeypatch,
                                                                tmp_path):  # fmt: skip
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "fastapi" else real(name, *a))  # fmt: skip
    rc, _, err = gsg("serve", tiny_map)
    assert rc == 2 and "pip install 'gsg[serve]'" in err
    out = tmp_path / "never"
    rc, _, err = gsg("run", *(a for s in TINY for a in ("--set", s)), "--out", out, "--serve")
    assert rc == 2 and "pip install 'gsg[serve]'" in err and not (out / "manifest.json").exists()


def test_serve_options_need_serve(gsg, tmp_path):
    rc, _, err = gsg("run", "--out", tmp_path / "m", "--port", 9999)
    assert rc == 2 and "--port is an option of --serve" in err


# ---------------------------------------------------------------------------------------------
# the page and the API description


def test_the_page_loads_nothing_from_elsewhere(client):
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    refs = re.findall(r'(?:src|href)="([^"]+)"', page.text)
    assert refs == ["data:,", "static/style.css", "static/app.js"]  # data:, = no favicon request
    js = client.get("/static/app.js").text
    css = client.get("/static/style.css").text
    # the only URL in the script is the SVG namespace, which is a name, not a fetch
    assert re.findall(r"https?://[^\s\"']+", js) == ["http://www.w3.org/2000/svg"]
    assert "http" not in css and "@import" not in css
    assert "default-src 'self'" in page.headers["content-security-policy"]
    assert page.headers["referrer-policy"] == "no-referrer"


def test_openapi_is_served_and_docs_are_off(client):
    spec = client.get("/openapi.json").json()
    assert {"/objects", "/graph", "/query", "/render", "/events", "/health"} <= set(spec["paths"])
    assert set(spec["paths"]["/render"]) == {"get", "post"}
    assert_error(client.get("/docs"), 404)
    assert_error(client.get("/redoc"), 404)


# ---------------------------------------------------------------------------------------------
# events and the store


def test_broadcaster_replays_history_delivers_from_threads_and_closes():
    events = EventBroadcaster()
    events.publish("frame", {"frame_index": 0, "x": np.float32(1.5), "bad": float("nan")})

    async def consume() -> list:
        sub, backlog = events.subscribe(after=0)
        got = [(e.id, e.kind, e.data.get("frame_index")) for e in backlog]
        assert backlog[0].data["x"] == 1.5 and backlog[0].data["bad"] is None
        t = threading.Thread(target=lambda: [events.publish("frame", {"frame_index": i})
                                             for i in range(1, 4)] + [events.close()])  # fmt: skip
        t.start()
        while True:
            ev = await asyncio.wait_for(sub.queue.get(), timeout=10)
            if ev is None:
                break
            got.append((ev.id, ev.kind, ev.data["frame_index"]))
        t.join(10)
        late, backlog2 = events.subscribe(after=2)
        assert [e.id for e in backlog2] == [3, 4] and await late.queue.get() is None
        return got

    assert asyncio.run(consume()) == [(1, "frame", 0), (2, "frame", 1), (3, "frame", 2),
                                      (4, "frame", 3)]  # fmt: skip


def test_every_view_during_a_run_is_one_whole_frame(tmp_path):
    """Views built from snapshots while the run goes on: objects, graph and query index of one
    view agree, and versions only grow."""
    config = load_run_config(None, [*TINY, "source.frames=5"])
    srv = live_map_server(config, host="127.0.0.1", port=0, token=None).start()
    views, done = [], threading.Event()

    def watch():
        deadline = time.monotonic() + 300
        while not done.is_set() and time.monotonic() < deadline:
            v = srv.service.store.current()
            if v is not None and (not views or views[-1] is not v):
                views.append(v)
            time.sleep(0.002)

    t = threading.Thread(target=watch)
    t.start()
    try:
        run_mapping(config, tmp_path / "m", listeners=(srv.listener,))
    finally:
        done.set()
        t.join(30)
        srv.stop()
    last = srv.service.store.current()  # the watcher may not have run since the final swap
    if views[-1] is not last:
        views.append(last)
    assert len(views) >= 2 and views[-1].saved and not views[0].saved
    assert [v.version for v in views] == sorted({v.version for v in views})
    for v in views:
        ids = [r["id"] for r in v.records]
        assert ids == sorted(v.objects.ids()) == [int(i) for i in v.query_map.ids]
        assert ids == [n["id"] for n in v.graph["nodes"] if n["kind"] == "object"]
        counts = np.bincount(v.gaussians.object_ids.numpy().clip(0), minlength=max(ids) + 1)
        assert [r["n_gaussians"] for r in v.records] == [int(counts[i]) for i in ids]
    final = views[-1]
    saved = json.loads((tmp_path / "m" / "objects.json").read_text())
    assert final.records == saved and object_ids(final.query_map.graph) == [r["id"] for r in saved]


# ---------------------------------------------------------------------------------------------
# gsg run --serve, for real


def _stderr_lines(proc: subprocess.Popen, lines: list[str]) -> threading.Thread:
    def pump():
        for line in proc.stderr:
            lines.append(line)

    t = threading.Thread(target=pump, daemon=True)
    t.start()
    return t


def _wait_for_url(lines: list[str], proc: subprocess.Popen, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in lines:
            m = re.search(r"serving .* at (http://\S+?/)[;\s]", line)
            if m:
                return m.group(1)
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError("no URL announced:\n" + "".join(lines))


def _read_events(base: str, until: str, timeout: float, on_event=None) -> list[tuple[str, dict]]:
    """(kind, data) of the SSE stream until an event of kind ``until`` (bounded in time);
    ``on_event(kind, data)`` is called on each as it comes."""
    got: list[tuple[str, dict]] = []
    deadline = time.monotonic() + timeout
    with httpx.stream("GET", base + "events", timeout=httpx.Timeout(10, read=30)) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        kind = None
        for line in r.iter_lines():
            if time.monotonic() > deadline:
                raise AssertionError(f"no {until} event within {timeout} s: {got}")
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: "):
                got.append((kind, json.loads(line[6:])))
                if on_event is not None:
                    on_event(*got[-1])
                if kind == until:
                    return got
    raise AssertionError(f"the stream ended before {until}: {got}")


@pytest.mark.slow
def test_events_of_a_real_gsg_run_serve_then_the_final_map_is_queryable(tmp_path, gsg):
    out = tmp_path / "live"
    cmd = [sys.executable, "-m", "gsg_core.cli.main", "run",
           *(a for s in [*TINY, "source.frames=5"] for a in ("--set", s)),
           "--out", str(out), "--serve", "--port", "0"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    lines: list[str] = []
    try:
        _stderr_lines(proc, lines)
        base = _wait_for_url(lines, proc, timeout=120)
        during: list = []

        def render_while_mapping(kind, data):  # the server renders beside the mapping kernels
            if kind == "frame" and data["frame_index"] == 1:
                r = httpx.get(base + "render", params={"frame": 0}, timeout=120)
                during.append((r.status_code, httpx.get(base + "health", timeout=30).json()))

        events = _read_events(base, "run_finished", 240, render_while_mapping)
        assert during and during[0][0] == 200, during
        kinds = [k for k, _ in events]
        frames = [d["frame_index"] for k, d in events if k == "frame"]
        assert kinds[0] == "run_started" and frames == [0, 1, 2, 3, 4]
        final = kinds.index("map_saved")
        assert events[final][1]["final"] is True and kinds[final - 1] == "frame"
        assert kinds[-1] == "run_finished" and events[-1][1]["ok"] is True
        first_frame = events[kinds.index("frame")][1]
        assert len(first_frame["pose"]) == 4 and first_frame["camera"]["width"] == 64
        h = httpx.get(base + "health", timeout=30).json()
        assert h["phase"] == "finished" and h["map"]["saved"] is True
        assert h["map"]["version"] == events[final][1]["version"]
        r = httpx.get(base + "query", params={"q": QUERY}, timeout=30)
        rc, printed, err = gsg("query", out, QUERY, "--json")
        assert rc == 0, err
        assert no_seconds(r.json()) == no_seconds(json.loads(printed))
        objs = httpx.get(base + "objects", timeout=30).json()
        assert objs == json.loads((out / "objects.json").read_text())
        img = httpx.get(base + "render", params={"frame": 4, "mode": "objects"}, timeout=60)
        assert img.status_code == 200 and png(img.content).shape == (48, 64, 3)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        assert "mapped 5 frames" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_update_serve_exits_after_linger(tiny_map, gsg, tmp_path):
    out = tmp_path / "m2"
    rc, printed, err = gsg("update", tiny_map, *(a for s in TINY for a in ("--set", s)),
                           "--out", out, "--serve", "--port", 0, "--linger", 0, "--json")  # fmt: skip
    assert rc == 0, err
    assert "serving the map as it is built at http://127.0.0.1:" in err
    assert json.loads(printed)["frames"] == 3 and (out / "manifest.json").exists()


def test_numba_is_made_thread_safe_before_a_live_run():
    code = ("import numba, os\nfrom gsg_core.serve.live import use_threadsafe_numba\n"
            "print(use_threadsafe_numba(), numba.config.THREADING_LAYER,"
            " os.environ.get('OMP_WAIT_POLICY'))")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_THREADING_LAYER",
                                                             "OMP_WAIT_POLICY")}  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120, check=True).stdout.split()  # fmt: skip
    import importlib.util

    if not any(importlib.util.find_spec(f"numba.np.ufunc.{m}pool") for m in ("tbb", "omp")):
        pytest.skip("numba has no tbb or omp layer here")
    # whether tbb loads is asked of a fresh process too (this one may hold a libtbb that another
    # package loaded, which a fresh process lacks)
    probe = subprocess.run([sys.executable, "-c", "import numba.np.ufunc.tbbpool"], env=env,
                           capture_output=True, timeout=120)  # fmt: skip
    want = "tbb" if probe.returncode == 0 else "omp"
    assert out == ["True", want, "PASSIVE"]


def test_without_a_thread_safe_numba_renders_wait_for_the_run(server, client):
    from gsg_core.serve.store import RunStatus

    store = server.service.store
    before = store.status()
    server.service.render_while_mapping = False
    try:
        store.set_status(RunStatus("mapping", "run", 2))
        r = client.get("/render", params={"frame": 0})
        assert_error(r, 503, "until the run has finished")
        assert r.headers["retry-after"] == "5"
        assert client.get("/query", params={"q": QUERY}).status_code == 200
        store.set_status(RunStatus("finished", "run", 2))
        assert client.get("/render", params={"frame": 0}).status_code == 200
    finally:
        server.service.render_while_mapping = True
        store.set_status(before)


@pytest.mark.slow
def test_bench_serve_loads_a_live_run():
    # a fresh process, as the command runs: numba's thread-safe layer is chosen before the run
    cmd = [sys.executable, "-m", "gsg_core.cli.main", "bench", "serve", "--preset", "small",
           "--frames", "4", "--width", "64", "--height", "48", "--seconds", "2", "--clients", "3",
           "--render-share", "0.5", "--json"]  # fmt: skip
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    assert done.returncode == 0, done.stderr
    rep = json.loads(done.stdout)
    assert rep["renders_while_mapping"] is True
    q, r = rep["queries"], rep["renders"]
    assert q["requests"] > 0 and r["requests"] > 0 and rep["all"]["errors"] == 0
    assert rep["all"]["requests"] == q["requests"] + r["requests"]
    assert 0 < rep["renders_not_cached"]["requests"] <= r["requests"]
    assert q["p50_ms"] <= q["p99_ms"] <= q["max_ms"] and q["server_p50_ms"] <= q["p50_ms"]
    assert rep["n_objects"] > 0 and rep["map_versions_seen"] >= 1


def test_quick_queries_move_to_the_event_loop_with_the_same_answers(server, client):
    service = server.service
    times = service._query_seconds
    times["semantic"].clear()
    params = {"q": "a plant", "mode": "semantic"}
    in_thread = no_seconds(client.get("/query", params=params).json())
    assert not service.query_is_quick("semantic")  # one answer is not enough
    times["semantic"].extend([0.001] * 20)
    assert service.query_is_quick("semantic")
    inline = no_seconds(client.get("/query", params=params).json())
    assert inline == in_thread and inline["results"]
    times["llm"].extend([0.001] * 20)
    assert not service.query_is_quick("llm")  # asks a server: never on the event loop
    times["semantic"].append(1.0)  # one slow answer: back to a worker thread
    assert not service.query_is_quick("semantic")
