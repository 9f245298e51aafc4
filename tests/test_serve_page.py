"""The page of ``gsg serve`` in a real browser (headless Chromium driven by selenium): a query
highlights the object /query answers, on the plan and in the rendered view, and the change log
follows /events. Needs the Debian packages chromium and chromium-driver (scripts/setup.sh installs
them where apt is available); skips otherwise.

The screenshot is kept under pytest's tmp_path; set GSG_SCREENSHOT_DIR to also copy it there.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")

from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402

from gsg_core.config import load_run_config  # noqa: E402
from gsg_core.run import run_mapping  # noqa: E402
from gsg_core.serve.server import live_map_server, saved_map_server  # noqa: E402

TINY = ["source.width=64", "source.height=48", "source.frames=3", "mapping.final_iterations=2"]
QUERY = "the laptop on the desk"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")

pytestmark = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason="needs Chromium and chromedriver (apt-get install chromium chromium-driver; "
    "scripts/setup.sh does it where apt is available)",
)


def wait(what: str, cond, timeout: float = 60.0, detail=None):
    """Poll ``cond`` until it is truthy; on time-out say what the page showed (``detail()``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.1)
    seen = f"; the page shows {detail()}" if detail is not None else ""
    raise AssertionError(f"timed out after {timeout} s waiting for {what}{seen}")


@pytest.fixture
def browser():
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1280,1000", "--no-first-run", "--disable-extensions"):  # fmt: skip
        opts.add_argument(a)
    driver = webdriver.Chrome(service=Service(executable_path=DRIVER), options=opts)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("page") / "map"
    run_mapping(load_run_config(None, TINY), out)
    return out


def selected_ids(driver) -> list[str]:
    rects = driver.find_elements(By.CSS_SELECTOR, '#plan rect[data-selected="true"]')
    return [r.get_attribute("data-id") for r in rects]


def test_a_query_highlights_its_answer_on_the_plan_and_in_the_view(browser, tiny_map, tmp_path):
    srv = saved_map_server(str(tiny_map), None, [], host="127.0.0.1", port=0, token=None).start()
    # the page's first view (a frame render) is made to finish after the query's view: the page
    # must still end up showing the view asked for last
    first_render = srv.service.render_frame
    calls = []
    slow_done = threading.Event()

    def slow_first_render(*args, **kwargs):
        calls.append(1)
        if len(calls) > 1:
            return first_render(*args, **kwargs)
        time.sleep(3.0)
        try:
            return first_render(*args, **kwargs)
        finally:
            slow_done.set()

    srv.service.render_frame = slow_first_render
    try:
        objects = httpx.get(srv.url + "objects", timeout=30).json()
        browser.get(srv.url)
        boxed = [o for o in objects if o["bbox_min"] is not None]
        wait("the plan", lambda: len(browser.find_elements(By.CSS_SELECTOR, "#plan rect.obj"))
             == len(boxed))  # fmt: skip
        rows = browser.find_elements(By.CSS_SELECTOR, "#objects tbody tr")
        assert [r.get_attribute("data-id") for r in rows] == [str(o["id"]) for o in objects]
        box = browser.find_element(By.ID, "query")
        box.send_keys(QUERY)
        box.send_keys(Keys.ENTER)
        answer = httpx.get(srv.url + "query", params={"q": QUERY, "mode": "hierarchical"},
                           timeout=30).json()["results"][0]["id"]  # fmt: skip
        assert wait("a selected object", lambda: selected_ids(browser)) == [str(answer)]
        first = wait("the answers", lambda: browser.find_elements(By.CSS_SELECTOR, "#answers li"))
        assert first[0].get_attribute("data-id") == str(answer)
        view = browser.find_element(By.ID, "view")

        def shown(width: int) -> bool:
            return (view.get_attribute("data-highlight") == str(answer)
                    and browser.execute_script("return arguments[0].naturalWidth", view) == width)  # fmt: skip

        def view_state() -> str:
            width = browser.execute_script("return arguments[0].naturalWidth", view)
            note = browser.find_element(By.ID, "view-note").text
            return f"highlight={view.get_attribute('data-highlight')!r} width={width} note={note!r}"

        # POST /render, 400 wide
        wait("the view looking at the answer", lambda: shown(400), detail=view_state)
        assert slow_done.wait(30)  # the stale first view has arrived by now, and is not shown
        time.sleep(0.5)
        assert shown(400), view_state()
        shot = tmp_path / "serve_page.png"
        assert browser.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
        browser.find_element(By.ID, "look").click()
        wait("the highlighted frame view", lambda: shown(64), detail=view_state)  # GET /render?frame=K
        origin = srv.url.rstrip("/")
        loaded = browser.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name)")
        assert loaded and all(u.startswith(origin) or u.startswith("blob:") for u in loaded)
        if os.environ.get("GSG_SCREENSHOT_DIR"):
            shutil.copy(shot, Path(os.environ["GSG_SCREENSHOT_DIR"]) / "serve_page.png")
    finally:
        srv.stop()


def test_the_change_log_follows_a_live_run(browser, tmp_path):
    config = load_run_config(None, [*TINY, "source.frames=4"])
    srv = live_map_server(config, host="127.0.0.1", port=0, token=None).start()
    run = threading.Thread(target=run_mapping, args=(config, tmp_path / "m"),
                           kwargs={"listeners": (srv.listener,)})  # fmt: skip
    try:
        browser.get(srv.url)
        wait("the page", lambda: "waiting" in browser.find_element(By.ID, "status").text
             or "serving" in browser.find_element(By.ID, "status").text)  # fmt: skip
        run.start()
        log = browser.find_element(By.ID, "log")
        wait("the final save in the log", lambda: "map saved (final)" in log.text, timeout=240)
        wait("the end of the run in the log", lambda: "run finished" in log.text)
        assert "gsg run started" in log.text
        srv.events.publish("change", {"type": "disappeared", "object_id": 3, "label": "chair",
                                      "center": [1.0, 2.0, 0.5], "frame": 3, "timestamp": 0.1})  # fmt: skip
        wait("a change event", lambda: "disappeared chair #3 (1.00, 2.00, 0.50) at frame 3"
             in log.text)  # fmt: skip
        n = len(httpx.get(srv.url + "objects", timeout=30).json())
        wait("the final map on the plan", lambda: len(
            browser.find_elements(By.CSS_SELECTOR, "#objects tbody tr")) == n and
            "finished" in browser.find_element(By.ID, "status").text)  # fmt: skip
        wait("the view of the last frame",
             lambda: browser.find_element(By.ID, "view").get_attribute("data-frame") == "3")
    finally:
        if run.is_alive():
            run.join(240)
        srv.stop()
