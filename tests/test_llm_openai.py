"""The ``openai`` plugin against a real local HTTP server with scripted replies."""

from __future__ import annotations

import email.utils
import json
import logging
import re
import shutil
import socket
import ssl
import struct
import subprocess
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from gsg_core.config import config_to_dict, load_run_config
from gsg_core.errors import ConfigError, LLMError
from gsg_core.interfaces import ObjectLabels, ObjectSummary
from gsg_plugins.llm import openai_compat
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


ENDLESS_LIMIT = 64 << 20  # an "endless" reply stops here, so a client that reads on ends too


class ScriptedServer:
    """Replies in order: ("ok", content) | ("status", code[, headers[, body]]) |
    ("slow", seconds, content) | ("raw", bytes) | ("short", content): Content-Length 100 bytes
    longer than the body | ("close",): no reply | ("reset",): TCP reset | ("garbage",): not HTTP |
    ("drip_head",) / ("drip_body",): one byte per second in the status line / in the body |
    ("endless", code): a body without end (up to ENDLESS_LIMIT; ``sent`` counts its bytes).
    Past the end of the script it answers 400, which the client does not retry."""

    def __init__(self, script):
        self.script = list(script)
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        self.sent = 0
        self.done = threading.Event()  # set once a reply has been written or given up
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
                    self._reply(step)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up
                finally:
                    outer.done.set()

            def _reply(self, step):
                kind = step[0]
                if kind == "status":
                    extra = step[2] if len(step) > 2 else {}
                    data = step[3].encode() if len(step) > 3 else b'{"error": "scripted"}'
                    self._send(step[1], data, extra)
                elif kind == "raw":
                    self._send(200, step[1])
                elif kind == "close":
                    self.close_connection = True
                elif kind == "reset":
                    self.connection.setsockopt(
                        socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0)
                    )
                    self.connection.close()
                elif kind == "garbage":
                    self.wfile.write(b"hello, this is not HTTP\r\n\r\n")
                elif kind == "drip_head":
                    for byte in b"HTTP/1.0 200 OK\r\nContent-Length: 2\r\n\r\n{}":
                        self.wfile.write(bytes([byte]))
                        time.sleep(1.0)
                elif kind == "drip_body":
                    self._head(200, {"Content-Length": "60"})
                    for _ in range(60):
                        self.wfile.write(b" ")
                        time.sleep(1.0)
                elif kind == "endless":
                    self._head(step[1], {})
                    block = b"x" * 65536
                    while outer.sent < ENDLESS_LIMIT:
                        self.wfile.write(block)
                        outer.sent += len(block)
                else:
                    if kind == "slow":
                        time.sleep(step[1])
                    content = step[-1] if isinstance(step[-1], str) else json.dumps(step[-1])
                    env = {"choices": [{"message": {"role": "assistant", "content": content}}]}
                    data = json.dumps(env).encode()
                    if kind == "short":
                        self._head(200, {"Content-Length": str(len(data) + 100)})
                        self.wfile.write(data)
                    else:
                        self._send(200, data)

            def _head(self, code, extra):
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                for k, v in extra.items():
                    self.send_header(k, v)
                self.end_headers()

            def _send(self, code, data, extra=None):
                self._head(code, {"Content-Length": str(len(data)), **(extra or {})})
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


def test_not_a_chat_completion_is_retried_like_a_transport_failure(serve):
    s, llm = serve([("raw", b"<html>proxy error</html>")] * 3)
    with pytest.raises(LLMError, match="after 3 attempts: the server's reply is not a chat"):
        llm.classify(OBJECTS)
    assert len(s.requests) == 3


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


# ---------------------------------------------------------------------------------------------
# bounded requests: one deadline for the whole request, a cap on the body


@pytest.mark.parametrize("step", [("drip_head",), ("drip_body",)])
def test_a_reply_dripping_one_byte_per_second_fails_within_the_timeout(serve, step):
    s, llm = serve([step], timeout=2.0, max_retries=0)
    t0 = time.perf_counter()
    with pytest.raises(LLMError, match=r"after 1 attempts: no complete reply within 2.0 s"):
        llm.classify(OBJECTS)
    assert time.perf_counter() - t0 < 2.0 + 1.0


def test_an_endless_body_stops_at_max_response_bytes(serve):
    s, llm = serve([("endless", 200)], max_retries=0, max_response_bytes=1 << 20)
    t0 = time.perf_counter()
    with pytest.raises(LLMError, match=r"longer than llm.max_response_bytes \(1048576 bytes\)"):
        llm.classify(OBJECTS)
    assert time.perf_counter() - t0 < 5.0
    assert s.done.wait(10.0)  # the server's writes failed: the client stopped reading
    assert s.sent < ENDLESS_LIMIT // 2


def test_an_endless_error_body_is_not_read_to_its_end(serve):
    s, llm = serve([("endless", 503)], max_retries=0)
    with pytest.raises(LLMError, match=r"after 1 attempts: HTTP 503 Service Unavailable: x{300}$"):
        llm.classify(OBJECTS)
    assert s.done.wait(10.0) and s.sent < ENDLESS_LIMIT // 2


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make a certificate")
def test_https_replies_are_bounded_too(serve, tmp_path, monkeypatch):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-keyout", str(key), "-out", str(cert), "-subj", "/CN=127.0.0.1",
                    "-addext", "subjectAltName=IP:127.0.0.1"], check=True, capture_output=True)  # fmt: skip
    monkeypatch.setenv("SSL_CERT_FILE", str(cert))  # the client trusts this certificate
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(cert, key)
    for script, timeout in ([("ok", GOOD)], 2.0), ([("drip_body",)], 1.0):
        s, _ = serve(script)
        s.httpd.socket = ctx.wrap_socket(s.httpd.socket, server_side=True)
        url = s.url.replace("http://", "https://")
        llm = OpenAICompatLLM(OpenAIConfig(base_url=url, timeout=timeout, max_retries=0))
        t0 = time.perf_counter()
        if script[0][0] == "ok":
            assert len(llm.classify(OBJECTS)) == 3
        else:
            with pytest.raises(LLMError, match="no complete reply within 1.0 s"):
                llm.classify(OBJECTS)
        assert time.perf_counter() - t0 < timeout + 1.0


def test_max_response_bytes_is_the_exact_limit(serve):
    size = len(json.dumps({"choices": [{"message": {"role": "assistant",
                                                    "content": json.dumps(GOOD)}}]}))  # fmt: skip
    _, llm = serve([("ok", GOOD)], max_response_bytes=size)
    assert len(llm.classify(OBJECTS)) == 3
    s, llm = serve([("ok", GOOD)], max_response_bytes=size - 1, max_retries=0)
    with pytest.raises(LLMError, match="longer than llm.max_response_bytes"):
        llm.classify(OBJECTS)
    assert len(s.requests) == 1


# ---------------------------------------------------------------------------------------------
# every transport failure: retried, then the fallback, then LLMError naming endpoint and cause

TRANSPORT_FAILURES = [
    (("short", GOOD), r"the reply ended early \(\d+ of \d+ bytes\)"),
    (("close",), "the server closed the connection without a reply"),
    (("reset",), "connection failed: .*reset"),
    (("garbage",), r"not an HTTP reply \(BadStatusLine: hello, this is not HTTP\)$"),
    (("raw", b'{"choices": [{"message": {"content": '), "the server's reply is not a chat"),
    (("raw", b'{"choices": [{"message": {"content": null}}]}'), "the reply's message content is"),
    (("slow", 1.0, GOOD), r"no complete reply within 0.3 s"),
]


@pytest.mark.parametrize("step, cause", TRANSPORT_FAILURES, ids=lambda v: str(v)[:20])
def test_transport_failures_are_retried(serve, step, cause):
    s, llm = serve([step, ("ok", GOOD)], timeout=0.3)
    assert len(llm.classify(OBJECTS)) == 3 and len(s.requests) == 2
    s, llm = serve([step] * 3, timeout=0.3)
    with pytest.raises(LLMError) as err:
        llm.classify(OBJECTS)
    msg = str(err.value)
    prefix = f"{s.url}/chat/completions: no usable reply after 3 attempts: "
    assert msg.startswith(prefix) and re.match(cause, msg[len(prefix) :]), msg
    assert SECRET not in msg and len(s.requests) == 3


@pytest.mark.parametrize("step, cause", TRANSPORT_FAILURES[:5], ids=lambda v: str(v)[:20])
def test_transport_failures_end_in_the_fallback(serve, caplog, step, cause):
    s, llm = serve([step] * 3, fallback="rules")
    with caplog.at_level(logging.WARNING):
        out = llm.classify([ObjectLabels(1, ("coffee table",)), ObjectLabels(2, ("vase",))])
    assert [c.category for c in out] == ["Asset", "Ordinary"]  # the rules' answers
    assert len(s.requests) == 3 and "answering classify with llm plugin 'rules'" in caplog.text


# ---------------------------------------------------------------------------------------------
# Retry-After


def test_retry_after_is_honoured_for_429_and_503_and_capped(serve, monkeypatch):
    waits: list[float] = []
    monkeypatch.setattr(openai_compat, "_sleep", waits.append)
    in_30_s = email.utils.formatdate(time.time() + 30, usegmt=True)
    s, llm = serve([("status", 429, {"Retry-After": "7"}),
                    ("status", 503, {"Retry-After": in_30_s}),
                    ("status", 503, {"Retry-After": "86400"}),
                    ("status", 500, {"Retry-After": "7"}),  # not 429/503: backoff only
                    ("status", 429, {"Retry-After": "soon"}),  # unreadable: backoff only
                    ("ok", GOOD)], max_retries=5, backoff=0.5, max_retry_after=60)  # fmt: skip
    assert len(llm.classify(OBJECTS)) == 3 and len(s.requests) == 6
    assert waits[0] == 7.0 and 28.0 <= waits[1] <= 30.0 and waits[2] == 60.0
    assert waits[3:] == [4.0, 8.0]  # 0.5 s doubled per retry
    waits.clear()
    s, llm = serve([("status", 429, {"Retry-After": "0"}), ("ok", GOOD)], backoff=0.5,
                   max_retry_after=0)  # fmt: skip
    llm.classify(OBJECTS)
    assert waits == [0.5]  # the backoff is the least wait


# ---------------------------------------------------------------------------------------------
# secrets in the config and in messages


@pytest.mark.parametrize(
    "value",
    ["sk-proj-Zq81xQ1rLw0aPj3kT6mV",  # a key with dashes
     "gsk_8Hq2ZkP0aLmN4rT6vW9xY1bC3dE5fG7hJ",  # a key that uses only letters, digits and '_'
     "9f86d081884c7d659a2feaa0c55ad015a3bf4f1b2b0b822cd15d6c15b0f00a08",  # 64 hex digits
     "export OPENAI_API_KEY"],
)  # fmt: skip
def test_a_key_in_api_key_env_is_refused_before_any_work_and_never_echoed(value):
    with pytest.raises(ConfigError) as err:
        load_run_config(None, ["llm.type=openai", f"llm.api_key_env={value}"])
    msg = str(err.value)
    assert msg.startswith("llm.api_key_env: expected the NAME of the environment variable")
    assert value not in msg and value[:8] not in msg


@pytest.mark.parametrize("name", ["OPENAI_API_KEY", "my_llm_key_2", "_K", ""])
def test_variable_names_are_accepted_and_written_as_given(name):
    cfg = load_run_config(None, ["llm.type=openai", f"llm.api_key_env='{name}'"])
    assert config_to_dict(cfg)["llm"]["api_key_env"] == name


@pytest.mark.parametrize("url", ["https://me:sk-url-SECRET-77@llm.example.com/v1",
                                 "http://sk-url-SECRET-77@llm.example.com/v1",
                                 "ftp://me:sk-url-SECRET-77@llm.example.com/v1",
                                 "me:sk-url-SECRET-77@llm.example.com/v1"])  # fmt: skip
def test_user_info_in_base_url_is_refused_and_never_echoed(url):
    with pytest.raises(ConfigError, match=r"^llm\.base_url: ") as err:
        load_run_config(None, ["llm.type=openai", f"llm.base_url={url}"])
    msg = str(err.value)
    assert "SECRET" not in msg and "me:" not in msg and "llm.example.com/v1" in msg


def test_messages_and_logs_never_show_the_key_or_url_user_info(serve, caplog):
    echo = f"upstream http://admin:hunter2@10.0.0.7:8000/v1 refused key {SECRET}"
    s, llm = serve([("status", 502, {}, echo)] * 3 + [("status", 401, {}, echo)])
    with caplog.at_level(logging.DEBUG), pytest.raises(LLMError) as err:
        llm.classify(OBJECTS)
    with pytest.raises(LLMError) as err401:
        llm.classify(OBJECTS)
    for text in (str(err.value), str(err401.value), caplog.text):
        assert "hunter2" not in text and "admin" not in text and SECRET not in text
        assert "upstream http://10.0.0.7:8000/v1 refused key ***" in text
    assert s.headers[0]["Authorization"] == f"Bearer {SECRET}"  # still sent to the server
