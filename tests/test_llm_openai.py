"""The ``openai`` plugin against a real local HTTP server with scripted replies."""

from __future__ import annotations

import json
import logging
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from gsg_core.errors import LLMError
from gsg_core.interfaces import ObjectLabels, ObjectSummary
from gsg_plugins.llm.openai_compat import OpenAICompatLLM, OpenAIConfig

SECRET = "sk-test-DO-NOT-LEAK-4242"
OBJECTS = [
    ObjectLabels(1, ("table", "desk")),
    ObjectLabels(2, ("cup",)),
    ObjectLabels(5, ("picture",)),
]
GOOD = {"objects": [{"idx": 1, "name": "table", "category": "Asset"},
                    {"idx": 2, "name": "cup", "category": "Ordinary"},
                    {"idx": 5, "name": "picture", "category": "Standalone"}]}  # fmt: skip


class ScriptedServer:
    """Replies in order: ("ok", content) | ("status", code) | ("slow", seconds, content) |
    ("raw", bytes). Past the end of the script it answers 400, which the client does not retry."""

    def __init__(self, script):
        self.script = list(script)
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):  # keep the test output clean
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append({"path": self.path, "body": body})
                outer.headers.append(dict(self.headers))
                step = outer.script.pop(0) if outer.script else ("status", 400)
                try:
                    if step[0] == "status":
                        self._send(step[1], b'{"error": "scripted"}')
                    elif step[0] == "raw":
                        self._send(200, step[1])
                    else:
                        if step[0] == "slow":
                            time.sleep(step[1])
                        content = step[-1] if isinstance(step[-1], str) else json.dumps(step[-1])
                        env = {"choices": [{"message": {"role": "assistant", "content": content}}]}
                        self._send(200, json.dumps(env).encode())
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def _send(self, code, data):
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.02,), daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def serve(monkeypatch):
    monkeypatch.setenv("GSG_TEST_LLM_KEY", SECRET)
    servers = []

    def start(script, **cfg):
        s = ScriptedServer(script)
        servers.append(s)
        opts = dict(base_url=s.url, model="test-model", api_key_env="GSG_TEST_LLM_KEY",
                    timeout=2.0, backoff=0.01, max_retries=2)  # fmt: skip
        opts.update(cfg)
        return s, OpenAICompatLLM(OpenAIConfig(**opts))

    yield start
    for s in servers:
        s.close()


def _cats(classes):
    return [(c.idx, c.name, c.category) for c in classes]


def test_good_reply(serve, caplog):
    caplog.set_level(logging.DEBUG)
    s, llm = serve([("ok", GOOD)])
    assert _cats(llm.classify(OBJECTS)) == [(1, "table", "Asset"), (2, "cup", "Ordinary"),
                                            (5, "picture", "Standalone")]  # fmt: skip
    (req,) = s.requests
    assert req["path"] == "/v1/chat/completions"
    body = req["body"]
    assert body["model"] == "test-model" and body["response_format"] == {"type": "json_object"}
    prompt = body["messages"][-1]["content"]
    assert '{"idx": 1, "labels": ["table", "desk"]}' in prompt and "Standalone" in prompt
    assert s.headers[0]["Authorization"] == f"Bearer {SECRET}"
    assert SECRET not in caplog.text


def test_no_key_no_auth_header(serve, monkeypatch):
    monkeypatch.delenv("GSG_TEST_LLM_KEY")
    s, llm = serve([("ok", GOOD)])
    llm.classify(OBJECTS)
    assert "Authorization" not in s.headers[0]


def test_malformed_json_then_good(serve):
    s, llm = serve([("ok", "{objects: [oops"), ("ok", "```json\n" + json.dumps(GOOD) + "\n```")])
    assert len(llm.classify(OBJECTS)) == 3
    assert len(s.requests) == 2
    follow_up = s.requests[1]["body"]["messages"]
    assert follow_up[-2] == {"role": "assistant", "content": "{objects: [oops"}
    assert "not valid JSON" in follow_up[-1]["content"]


def test_missing_object_twice_is_a_clear_error(serve):
    partial = {"objects": GOOD["objects"][:2]}
    s, llm = serve([("ok", partial), ("ok", partial), ("ok", GOOD)])
    with pytest.raises(LLMError, match=r"idx \[5\] are missing"):
        llm.classify(OBJECTS)
    assert len(s.requests) == 2  # exactly one validation retry


def test_unknown_category_then_good(serve):
    bad = json.loads(json.dumps(GOOD))
    bad["objects"][0]["category"] = "Furniture"
    s, llm = serve([("ok", bad), ("ok", GOOD)])
    assert _cats(llm.classify(OBJECTS))[0] == (1, "table", "Asset")
    assert "unknown category 'Furniture'" in s.requests[1]["body"]["messages"][-1]["content"]


def test_invalid_twice_falls_back_to_rules_when_configured(serve, caplog):
    bad = json.loads(json.dumps(GOOD))
    bad["objects"][2]["category"] = "Decoration"
    s, llm = serve([("ok", bad), ("ok", bad)], fallback="rules")
    with caplog.at_level(logging.WARNING):
        out = llm.classify([ObjectLabels(1, ("coffee table",)), ObjectLabels(2, ("vase",))])
    assert [c.category for c in out] == ["Asset", "Ordinary"]  # the rules' answers
    assert "answering classify with llm plugin 'rules'" in caplog.text


def test_slow_reply_times_out_and_is_retried(serve):
    s, llm = serve([("slow", 1.0, GOOD), ("ok", GOOD)], timeout=0.2)
    t0 = time.perf_counter()
    assert len(llm.classify(OBJECTS)) == 3
    assert len(s.requests) == 2 and time.perf_counter() - t0 < 1.0


def test_500_then_success_and_500_forever(serve):
    s, llm = serve([("status", 500), ("ok", GOOD)])
    assert len(llm.classify(OBJECTS)) == 3 and len(s.requests) == 2
    s2, llm2 = serve([("status", 503)] * 5)
    with pytest.raises(LLMError, match="after 3 attempts: HTTP 503"):
        llm2.classify(OBJECTS)
    assert len(s2.requests) == 3  # max_retries=2: bounded, stops by itself


def test_client_errors_are_not_retried_and_never_show_the_key(serve):
    s, llm = serve([("status", 401), ("ok", GOOD)])
    with pytest.raises(LLMError, match="HTTP 401") as err:
        llm.classify(OBJECTS)
    assert len(s.requests) == 1 and SECRET not in str(err.value)


def test_not_a_chat_completion(serve):
    _, llm = serve([("raw", b"<html>proxy error</html>")])
    with pytest.raises(LLMError, match="not a chat completion"):
        llm.classify(OBJECTS)


def test_connection_refused_is_bounded(serve):
    s, llm = serve([])
    s.close()
    with pytest.raises(LLMError, match="after 3 attempts: connection failed"):
        llm.classify(OBJECTS)


def test_json_schema_format_and_batches(serve):
    objs = [ObjectLabels(i, ("cup",)) for i in range(5)]
    replies = [("ok", {"objects": [{"idx": i, "name": "cup", "category": "Ordinary"} for i in b]})
               for b in ([0, 1], [2, 3], [4])]  # fmt: skip
    s, llm = serve(replies, response_format="json_schema", batch_size=2)
    assert [c.idx for c in llm.classify(objs)] == [0, 1, 2, 3, 4]
    assert len(s.requests) == 3
    rf = s.requests[0]["body"]["response_format"]
    assert rf["type"] == "json_schema" and rf["json_schema"]["strict"] is True
    cat = rf["json_schema"]["schema"]["properties"]["objects"]["items"]["properties"]["category"]
    assert cat["enum"] == ["Asset", "Ordinary", "Standalone"]
    s3, llm3 = serve([("ok", GOOD)], response_format="none")
    llm3.classify(OBJECTS)
    assert "response_format" not in s3.requests[0]["body"]


def test_choose_objects_and_parse_query(serve):
    objs = [ObjectSummary(3, "sofa", "Asset", 0, "room", (0.0, 0.0, 0.4)),
            ObjectSummary(13, "pillow", "Ordinary", 3, "sofa", (0.0, 0.0, 0.6)),
            ObjectSummary(14, "pillow", "Ordinary", 0, "room", (2.0, 0.0, 0.1))]  # fmt: skip
    s, llm = serve([("ok", {"ids": [99], "reason": "x"}), ("ok", {"ids": [13, "14"], "reason": "y"}),
                    ("ok", {"target": "pillow", "anchor": "sofa", "relation": "on"}),
                    ("ok", {"target": "", "anchor": None, "relation": None}),
                    ("ok", {"target": "red mug", "anchor": None, "relation": None})])  # fmt: skip
    assert llm.choose_objects("the pillow on the sofa", objs, 1) == [13]
    prompt = s.requests[0]["body"]["messages"][-1]["content"]
    assert "- sofa (id 3, Asset)" in prompt and "    - pillow (id 13, Ordinary)" in prompt
    assert "id 99 is not an object" in s.requests[1]["body"]["messages"][-1]["content"]
    p = llm.parse_query("the pillow on the sofa")
    assert (p.target, p.anchor, p.relation) == ("pillow", "sofa", "on")
    p = llm.parse_query("a red mug")
    assert (p.target, p.anchor, p.relation) == ("red mug", None, None)
    assert len(s.requests) == 5
