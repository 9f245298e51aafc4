"""LLM plugin ``openai``: any OpenAI-compatible chat-completions server, over plain HTTP.

Works with OpenAI, Ollama (``base_url: http://127.0.0.1:11434/v1``), vLLM and the llama.cpp
server; only the standard library is used (urllib). The API key is read from the environment
variable named by ``api_key_env`` and sent as a Bearer header; it is never logged or written into
an error message or an output, and neither is the user info of a URL.

One request is bounded in time and size: ``timeout`` covers connecting, sending, the reply headers
and the whole body, and a body longer than ``max_response_bytes`` is cut off. Every transport
failure (HTTP 5xx / 429, timeout, refused or reset connection, a reply that ends early or is not
HTTP, too long, or not a chat completion) is retried ``max_retries`` times with exponential
backoff, waiting at least what a 429 / 503 reply's Retry-After asks (at most ``max_retry_after``);
other 4xx replies fail at once. Each reply is validated (valid JSON; every object answered once; a
known category; chosen ids from the list); an invalid reply gets exactly one follow-up message
stating the error. When a request still fails, the plugin raises LLMError naming the endpoint and
the cause, or, when ``fallback`` names another LLM plugin (e.g. "rules"), answers with that one
(logged as a warning). Prompts are the template files in ``prompts/`` (``string.Template``;
override with ``prompts_dir``).
"""

from __future__ import annotations

import email.utils
import functools
import http.client
import io
import json
import logging
import os
import re
import socket
import string
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal, TypeVar

from gsg_core.errors import ConfigError, LLMError
from gsg_core.interfaces import (
    CATEGORIES,
    CATEGORY_DEFINITIONS,
    ObjectClass,
    ObjectLabels,
    ObjectSummary,
    ParsedQuery,
)
from gsg_core.registry import PluginSpec

log = logging.getLogger(__name__)

PROMPTS = Path(__file__).resolve().parent / "prompts"
T = TypeVar("T")

_sleep = time.sleep
"""The wait between two attempts (a module attribute so that tests can replace it)."""

VARIABLE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
USERINFO = re.compile(r"(?<=://)[^/?#\s]*@")
"""The ``user:password@`` part of a URL inside any text."""


@dataclass
class OpenAIConfig:
    """Options of the OpenAI-compatible chat-completions client."""

    base_url: str = "https://api.openai.com/v1"
    """Server base URL; the client POSTs to ``{base_url}/chat/completions``. User info
    (``https://user:key@host``) is refused, because the resolved config is written next to every
    output: put the key in the variable named by ``api_key_env``."""
    model: str = "gpt-4o"
    """Model name as the server knows it (e.g. 'llama3.1:8b' for Ollama)."""
    api_key_env: str = "OPENAI_API_KEY"
    """Name of the environment variable holding the API key (unset or empty: no auth header).
    Must be a variable name (letters, digits, '_', not starting with a digit); a value shaped like
    a key is refused."""
    timeout: float = 60.0
    """Seconds for one whole HTTP request: connect, send, reply headers and body. A reply not
    complete by then counts as a timeout (retried)."""
    max_response_bytes: int = 4 * 1024 * 1024
    """Longest reply body read, bytes (4 MiB); a longer one counts as a failed attempt (retried),
    so an endless or huge reply cannot fill memory."""
    max_retries: int = 3
    """Extra attempts after a transport failure (5xx, 429, timeout, connection error, truncated,
    oversized or malformed reply)."""
    backoff: float = 1.0
    """Seconds before the first retry; doubled for each further retry."""
    backoff_max: float = 30.0
    """Longest backoff between two retries, seconds."""
    max_retry_after: float = 60.0
    """Longest wait, seconds, that the Retry-After header of a 429 / 503 reply can ask for (seconds
    or an HTTP date); the wait before the retry is the longer of the backoff and this capped
    Retry-After. 0 = ignore Retry-After."""
    response_format: Literal["json_object", "json_schema", "none"] = "json_object"
    """Ask the server for JSON output: 'json_object', a strict 'json_schema', or nothing (for
    servers that reject the field)."""
    temperature: float = 0.0
    """Sampling temperature (0 = as deterministic as the server allows)."""
    max_tokens: int | None = None
    """Reply length limit sent to the server; null = the server's default."""
    batch_size: int = 50
    """Objects per classification request."""
    fallback: str | None = None
    """LLM plugin (built with its defaults) that answers when this one fails after its retries
    and the validation retry, e.g. 'rules'; null = raise LLMError."""
    prompts_dir: Path | None = None
    """Folder with classification.txt / retrieval.txt / query_parse.txt to use instead of the
    built-in templates."""

    def __post_init__(self) -> None:
        head, sep, rest = strip_userinfo(self.base_url).partition("/")
        shown = head.rpartition("@")[2] + sep + rest  # user info of a URL without a scheme, too
        if not self.base_url.startswith(("http://", "https://")):
            raise ConfigError(f"llm.base_url: expected an http(s) URL, got {shown!r}")
        if "@" in urllib.parse.urlsplit(self.base_url).netloc:
            raise ConfigError(
                f"llm.base_url: user info ('user:password@') is not allowed in {shown!r}: the "
                "resolved config is written next to every output; put the API key in the "
                "environment variable named by llm.api_key_env"
            )
        if self.api_key_env and (
            not VARIABLE_NAME.fullmatch(self.api_key_env) or looks_like_key(self.api_key_env)
        ):
            raise ConfigError(
                "llm.api_key_env: expected the NAME of the environment variable that holds the "
                "API key (letters, digits and '_', not starting with a digit, e.g. "
                "OPENAI_API_KEY), not the key itself (the value given is not shown)"
            )
        if not (
            self.timeout > 0
            and self.max_retries >= 0
            and self.batch_size >= 1
            and self.max_response_bytes >= 1
            and self.max_retry_after >= 0
        ):
            raise ConfigError(
                "llm: timeout must be > 0, max_retries >= 0, batch_size >= 1, "
                "max_response_bytes >= 1, max_retry_after >= 0"
            )


def strip_userinfo(text: str) -> str:
    """``text`` with the ``user:password@`` part of every URL in it removed."""
    return USERINFO.sub("", text)


def looks_like_key(name: str) -> bool:
    """True when a part of ``name`` between underscores is token-shaped: 20 or more characters
    mixing letters and digits (``gsk_8Hq...``, 64 hex digits), which variable names are not."""
    return any(
        len(p) >= 20 and any(c.isdigit() for c in p) and any(c.isalpha() for c in p)
        for p in name.split("_")
    )


# ---------------------------------------------------------------------------------------------
# transport: one request within a deadline and a size cap (plain functions and small classes)


class TransportFailure(Exception):
    """One attempt failed before a usable chat completion arrived; the message is the cause."""


TRANSPORT_ERRORS = (OSError, http.client.HTTPException, ValueError, TransportFailure)
"""What one attempt can raise besides HTTPError: every one is retried alike."""


def time_left(deadline: float) -> float:
    """Seconds until ``deadline`` (a ``time.monotonic`` value); TimeoutError once it has passed."""
    left = deadline - time.monotonic()
    if left <= 0:
        raise TimeoutError("the request deadline has passed")
    return left


class _DeadlineReader(io.RawIOBase):
    """Reads of a connected socket that all end by one deadline, however slowly bytes come."""

    def __init__(self, sock, deadline: float) -> None:
        super().__init__()
        self._sock, self._deadline = sock, deadline
        self._raw = sock.makefile("rb", buffering=0)

    def readable(self) -> bool:
        return True

    def readinto(self, buf) -> int:
        self._sock.settimeout(time_left(self._deadline))
        return self._raw.readinto(buf)

    def close(self) -> None:
        if not self.closed:
            self._raw.close()
        super().close()


class _DeadlineSocket:
    """A connected socket whose sends and reads end by ``deadline``; the rest is passed on."""

    def __init__(self, sock, deadline: float) -> None:
        self._sock, self._deadline = sock, deadline

    def makefile(self, mode: str = "rb", *args, **kwargs) -> io.BufferedReader:
        return io.BufferedReader(_DeadlineReader(self._sock, self._deadline))

    def sendall(self, data) -> None:
        self._sock.settimeout(time_left(self._deadline))
        self._sock.sendall(data)

    def __getattr__(self, name: str):
        return getattr(self._sock, name)


class _DeadlineConnect:
    """Mixin for an ``http.client`` connection: connect (TCP and a TLS handshake), send and read
    until the deadline given as ``deadline=`` (``time.monotonic`` seconds)."""

    def __init__(self, *args, deadline: float, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._deadline = deadline
        self._create_connection = self._open_socket

    def _open_socket(self, address, timeout=None, source_address=None) -> socket.socket:
        sock = socket.create_connection(address, time_left(self._deadline), source_address)
        try:
            sock.settimeout(time_left(self._deadline))  # bounds the whole TLS handshake
        except TimeoutError:
            sock.close()
            raise
        return sock

    def connect(self) -> None:
        self.timeout = time_left(self._deadline)
        super().connect()
        self.sock = _DeadlineSocket(self.sock, self._deadline)


class _HTTPConnection(_DeadlineConnect, http.client.HTTPConnection):
    pass


class _HTTPSConnection(_DeadlineConnect, http.client.HTTPSConnection):
    pass


class _HTTPHandler(urllib.request.HTTPHandler):
    def __init__(self, deadline: float) -> None:
        super().__init__()
        self._deadline = deadline

    def http_open(self, req):
        return self.do_open(functools.partial(_HTTPConnection, deadline=self._deadline), req)


class _HTTPSHandler(urllib.request.HTTPSHandler):
    def __init__(self, deadline: float) -> None:
        super().__init__()
        self._deadline = deadline

    def https_open(self, req):
        conn = functools.partial(_HTTPSConnection, deadline=self._deadline)
        return self.do_open(conn, req, context=self._context)


def open_within(req: urllib.request.Request, timeout: float):
    """``urlopen(req)`` (proxies and redirects as urllib does them) where connecting, sending,
    and reading the reply's headers and body all end within ``timeout`` seconds from now."""
    deadline = time.monotonic() + timeout
    opener = urllib.request.build_opener(_HTTPHandler(deadline), _HTTPSHandler(deadline))
    return opener.open(req, timeout=timeout)


def read_body(resp, cap: int) -> bytes:
    """The whole body of ``resp``, at most ``cap`` bytes; TransportFailure for a longer body or
    one that ends before its Content-Length."""
    too_long = TransportFailure(f"the reply is longer than llm.max_response_bytes ({cap} bytes)")
    declared = (resp.headers.get("Content-Length") or "").strip()
    chunked = "chunked" in (resp.headers.get("Transfer-Encoding") or "").lower()
    expected = int(declared) if declared.isdigit() and not chunked else None
    if expected is not None and expected > cap:
        raise too_long
    buf = bytearray()
    while len(buf) <= cap:
        chunk = resp.read(min(1 << 16, cap + 1 - len(buf)))
        if not chunk:
            break
        buf += chunk
    if len(buf) > cap:
        raise too_long
    if expected is not None and len(buf) < expected:
        raise TransportFailure(f"the reply ended early ({len(buf)} of {expected} bytes)")
    return bytes(buf)


def transport_cause(exc: BaseException, timeout: float) -> str:
    """One line saying why an attempt failed, for an exception of ``TRANSPORT_ERRORS``."""
    reason = getattr(exc, "reason", None) if isinstance(exc, urllib.error.URLError) else exc
    if not isinstance(reason, BaseException):
        return f"connection failed: {reason}"
    if isinstance(reason, TransportFailure):
        return str(reason)
    if isinstance(reason, TimeoutError):
        return f"no complete reply within {timeout} s"
    if isinstance(reason, http.client.IncompleteRead):
        more = f", {reason.expected} more expected" if reason.expected is not None else ""
        return f"the reply ended early ({len(reason.partial)} bytes read{more})"
    if isinstance(reason, http.client.RemoteDisconnected):
        return "the server closed the connection without a reply"
    if isinstance(reason, ConnectionError) or isinstance(exc, urllib.error.URLError):
        return f"connection failed: {reason}"
    text = " ".join(str(reason).split())[:200]
    if isinstance(reason, http.client.HTTPException):
        return f"not an HTTP reply ({type(reason).__name__}: {text})"
    return f"{type(reason).__name__}: {text}"


def parse_retry_after(value: str | None) -> float | None:
    """Seconds to wait from a Retry-After header value (delay-seconds or an HTTP date, a past
    date = 0); None when absent or unreadable."""
    if value is None:
        return None
    v = value.strip()
    if v.isdigit():
        return float(v)
    try:
        when = email.utils.parsedate_to_datetime(v)
    except (TypeError, ValueError, IndexError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=timezone.utc)
    return max(0.0, (when - datetime.now(timezone.utc)).total_seconds())


def error_detail(exc: urllib.error.HTTPError, limit: int = 300) -> str:
    """The first ``limit`` bytes of an HTTP error reply's body on one line ('' if unreadable)."""
    try:
        raw = exc.read(limit)
    except TRANSPORT_ERRORS:
        raw = b""
    finally:
        exc.close()
    return " ".join(raw.decode("utf-8", "replace").split())


class InvalidReply(Exception):
    """A reply that does not validate; the message is sent back to the model."""


def load_prompt(name: str, prompts_dir: Path | None = None) -> string.Template:
    p = Path(prompts_dir or PROMPTS) / name
    try:
        return string.Template(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"llm prompt template {p} cannot be read: {exc}") from None


def parse_json(content: str) -> Any:
    """The JSON value of a reply; a surrounding Markdown code fence is tolerated."""
    s = content.strip()
    if s.startswith("```"):
        s = s.split("\n", 1)[1] if "\n" in s else ""
        s = s.rsplit("```", 1)[0]
    try:
        return json.loads(s)
    except json.JSONDecodeError as exc:
        raise InvalidReply(
            f"the reply is not valid JSON ({exc.msg} at character {exc.pos})"
        ) from None


# ---------------------------------------------------------------------------------------------
# reply validation (plain functions)


def validate_classes(content: str, objects: Sequence[ObjectLabels]) -> list[ObjectClass]:
    data = parse_json(content)
    items = data.get("objects") if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise InvalidReply('expected {"objects": [...]} with one entry per object')
    want = {o.idx: o for o in objects}
    canon = {c.lower(): c for c in CATEGORIES}
    out: dict[int, ObjectClass] = {}
    for i, it in enumerate(items):
        if not isinstance(it, dict):
            raise InvalidReply(f"objects[{i}] is not an object")
        idx = it.get("idx")
        if isinstance(idx, str) and idx.strip().isdigit():
            idx = int(idx)
        if not isinstance(idx, int) or idx not in want:
            raise InvalidReply(
                f"objects[{i}] has idx {idx!r}, which is not one of the objects asked"
            )
        if idx in out:
            raise InvalidReply(f"object idx {idx} is answered twice")
        cat = it.get("category")
        if not isinstance(cat, str) or cat.strip().lower() not in canon:
            raise InvalidReply(
                f"object idx {idx} has unknown category {cat!r}; use one of {', '.join(CATEGORIES)}"
            )
        name = it.get("name")
        if not isinstance(name, str) or not name.strip():
            name = want[idx].labels[0] if want[idx].labels else "unknown"
        out[idx] = ObjectClass(idx, name.strip(), canon[cat.strip().lower()])
    missing = [o.idx for o in objects if o.idx not in out]
    if missing:
        raise InvalidReply(f"objects with idx {missing} are missing from the reply")
    return [out[o.idx] for o in objects]


def validate_choice(content: str, allowed: set[int], top_k: int) -> list[int]:
    data = parse_json(content)
    ids = data.get("ids") if isinstance(data, dict) else None
    if not isinstance(ids, list):
        raise InvalidReply('expected {"ids": [...]}')
    out: list[int] = []
    for v in ids:
        if isinstance(v, str) and v.strip().isdigit():
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool) or v not in allowed:
            raise InvalidReply(f"id {v!r} is not an object of the list")
        if v not in out:
            out.append(v)
    return out[:top_k]


def validate_parse(content: str) -> ParsedQuery:
    data = parse_json(content)
    if not isinstance(data, dict):
        raise InvalidReply('expected {"target": ..., "anchor": ..., "relation": ...}')
    target, anchor, rel = data.get("target"), data.get("anchor"), data.get("relation")
    if not isinstance(target, str) or not target.strip():
        raise InvalidReply('"target" must be a non-empty string')
    if anchor is not None and not isinstance(anchor, str):
        raise InvalidReply('"anchor" must be a string or null')
    anchor = anchor.strip() or None if isinstance(anchor, str) else None
    if rel not in ("on", "near", None):
        raise InvalidReply('"relation" must be "on", "near" or null')
    if anchor is None:
        rel = None
    elif rel is None:
        rel = "on"
    return ParsedQuery(target.strip(), anchor, rel)


CLASSES_SCHEMA = {
    "type": "object",
    "properties": {
        "objects": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "idx": {"type": "integer"},
                    "name": {"type": "string"},
                    "category": {"type": "string", "enum": list(CATEGORIES)},
                },
                "required": ["idx", "name", "category"],
                "additionalProperties": False,
            },
        }
    },
    "required": ["objects"],
    "additionalProperties": False,
}
CHOICE_SCHEMA = {
    "type": "object",
    "properties": {
        "ids": {"type": "array", "items": {"type": "integer"}},
        "reason": {"type": "string"},
    },
    "required": ["ids", "reason"],
    "additionalProperties": False,
}
PARSE_SCHEMA = {
    "type": "object",
    "properties": {
        "target": {"type": "string"},
        "anchor": {"type": ["string", "null"]},
        "relation": {"type": ["string", "null"], "enum": ["on", "near", None]},
    },
    "required": ["target", "anchor", "relation"],
    "additionalProperties": False,
}


def hierarchy_text(objects: Sequence[ObjectSummary]) -> str:
    """Indented tree: room, its objects, and what stands on them."""
    kids: dict[int, list[ObjectSummary]] = {}
    for o in objects:
        kids.setdefault(o.parent if o.parent is not None else 0, []).append(o)
    lines = ["room (id 0)"]

    def walk(pid: int, depth: int) -> None:
        for o in sorted(kids.get(pid, []), key=lambda x: x.id):
            lines.append(f"{'  ' * depth}- {o.label} (id {o.id}, {o.category})")
            if o.id != pid:
                walk(o.id, depth + 1)

    walk(0, 1)
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# the client


class OpenAICompatLLM:
    """Classifier, object chooser and query parser over an OpenAI-compatible server."""

    def __init__(self, cfg: OpenAIConfig) -> None:
        self.cfg = cfg
        self.url = cfg.base_url.rstrip("/") + "/chat/completions"
        self.templates = {
            k: load_prompt(f"{k}.txt", cfg.prompts_dir)
            for k in ("classification", "retrieval", "query_parse")
        }
        self._fallback = None

    # -- HTTP --------------------------------------------------------------------------------
    def _key(self) -> str:
        return os.environ.get(self.cfg.api_key_env, "").strip() if self.cfg.api_key_env else ""

    def redact(self, text: str) -> str:
        """``text`` without URL user info and without the API key, fit for a log or an error."""
        text = strip_userinfo(text)
        key = self._key()
        return text.replace(key, "***") if len(key) >= 4 else text

    def _headers(self) -> dict[str, str]:
        h = {"Content-Type": "application/json", "Accept": "application/json"}
        key = self._key()
        if key:
            h["Authorization"] = f"Bearer {key}"
        return h

    def _body(self, messages: list[dict], schema_name: str, schema: dict) -> dict:
        body: dict[str, Any] = {
            "model": self.cfg.model,
            "messages": messages,
            "temperature": self.cfg.temperature,
        }
        if self.cfg.max_tokens is not None:
            body["max_tokens"] = self.cfg.max_tokens
        if self.cfg.response_format == "json_object":
            body["response_format"] = {"type": "json_object"}
        elif self.cfg.response_format == "json_schema":
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": schema_name, "strict": True, "schema": schema},
            }
        return body

    def post(self, body: dict) -> str:
        """One chat completion; the reply's message content. Retries transport failures; after
        the last attempt (or at once for a 4xx other than 429) LLMError naming URL and cause."""
        data = json.dumps(body).encode("utf-8")
        delay, last = self.cfg.backoff, ""
        attempts = self.cfg.max_retries + 1
        for attempt in range(attempts):
            req = urllib.request.Request(
                self.url, data=data, headers=self._headers(), method="POST"
            )
            retry_after = None
            try:
                with open_within(req, self.cfg.timeout) as resp:
                    raw = read_body(resp, self.cfg.max_response_bytes)
                return self._content(raw)
            except urllib.error.HTTPError as exc:
                detail = error_detail(exc)
                if exc.code < 500 and exc.code != 429:
                    raise LLMError(
                        self.redact(f"{self.url}: HTTP {exc.code} {exc.reason}: {detail}")
                    ) from None
                last = f"HTTP {exc.code} {exc.reason}: {detail}"
                if exc.code in (429, 503):
                    retry_after = parse_retry_after(exc.headers.get("Retry-After"))
            except TRANSPORT_ERRORS as exc:
                last = transport_cause(exc, self.cfg.timeout)
            if attempt + 1 < attempts:
                wait, asked = min(delay, self.cfg.backoff_max), ""
                if retry_after is not None:
                    wait = max(wait, min(retry_after, self.cfg.max_retry_after))
                    asked = (
                        f" (Retry-After {retry_after:.0f} s, at most {self.cfg.max_retry_after} s)"
                    )
                log.warning(
                    "%s",
                    self.redact(
                        f"llm {self.url}: {last}; retry {attempt + 1}/{self.cfg.max_retries} "
                        f"in {wait:.1f} s{asked}"
                    ),
                )
                _sleep(wait)
                delay *= 2
        raise LLMError(
            self.redact(f"{self.url}: no usable reply after {attempts} attempts: {last}")
        )

    def _content(self, raw: bytes) -> str:
        try:
            env = json.loads(raw)
            content = env["choices"][0]["message"]["content"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, IndexError, TypeError):
            raise TransportFailure(
                f"the server's reply is not a chat completion (first bytes: {raw[:120]!r})"
            ) from None
        if not isinstance(content, str):
            raise TransportFailure("the reply's message content is not text")
        return content

    # -- conversation with one validation retry -------------------------------------------------
    def ask(self, prompt: str, validate: Callable[[str], T], schema_name: str, schema: dict) -> T:
        """Send ``prompt``; validate the reply; on an invalid reply say why once and ask again."""
        messages = [
            {
                "role": "system",
                "content": "You are a precise assistant that replies with JSON only.",
            },
            {"role": "user", "content": prompt},
        ]
        error = ""
        for attempt in range(2):
            content = self.post(self._body(messages, schema_name, schema))
            try:
                return validate(content)
            except InvalidReply as exc:
                error = str(exc)
                log.warning(
                    "llm %s (%s): invalid reply (%s)%s",
                    self.cfg.model,
                    schema_name,
                    error,
                    "; asking again" if attempt == 0 else "",
                )
                messages += [
                    {"role": "assistant", "content": content},
                    {
                        "role": "user",
                        "content": f"Your reply is invalid: {error}. Reply again with "
                        "JSON only, exactly in the form asked for.",
                    },
                ]
        raise LLMError(
            self.redact(
                f"llm {self.cfg.model} at {self.url}: reply still invalid after one retry: {error}"
            )
        )

    def _or_fallback(self, what: str, call: Callable[[], T], fallback: Callable[[Any], T]) -> T:
        try:
            return call()
        except LLMError as exc:
            if self.cfg.fallback is None:
                raise
            log.warning(
                "llm %s failed (%s); answering %s with llm plugin '%s'",
                self.cfg.model,
                exc,
                what,
                self.cfg.fallback,
            )
            return fallback(self.fallback_llm())

    def fallback_llm(self):
        """The fallback plugin, built once through the registry with its default options."""
        if self._fallback is None:
            from gsg_core.registry import default_registry

            reg = default_registry()
            spec = reg.get("llm", self.cfg.fallback, where="llm.fallback")
            self._fallback = reg.create("llm", self.cfg.fallback, spec.config_cls())
        return self._fallback

    # -- the LLMClassifier interface -------------------------------------------------------------
    def classify(self, objects: Sequence[ObjectLabels]) -> list[ObjectClass]:
        out: list[ObjectClass] = []
        objs = list(objects)
        for start in range(0, len(objs), self.cfg.batch_size):
            batch = objs[start : start + self.cfg.batch_size]
            prompt = self.templates["classification"].substitute(
                asset=CATEGORY_DEFINITIONS["Asset"],
                ordinary=CATEGORY_DEFINITIONS["Ordinary"],
                standalone=CATEGORY_DEFINITIONS["Standalone"],
                objects="\n".join(
                    json.dumps({"idx": o.idx, "labels": list(o.labels[:10])}) for o in batch
                ),
            )
            out += self._or_fallback(
                "classify",
                lambda p=prompt, b=batch: self.ask(
                    p, lambda c: validate_classes(c, b), "object_classes", CLASSES_SCHEMA
                ),
                lambda fb, b=batch: fb.classify(b),
            )
        return out

    def choose_objects(self, query: str, objects: Sequence[ObjectSummary], top_k: int) -> list[int]:
        objs = list(objects)
        listing = "\n".join(
            json.dumps(
                {
                    "id": o.id,
                    "label": o.label,
                    "category": o.category,
                    "parent": o.parent,
                    "center": list(o.center),
                }
            )
            for o in objs
        )
        prompt = self.templates["retrieval"].substitute(
            objects=listing,
            hierarchy=hierarchy_text(objs),
            query=query.replace('"', "'"),
            top_k=top_k,
        )
        allowed = {o.id for o in objs}
        return self._or_fallback(
            "choose_objects",
            lambda: self.ask(
                prompt, lambda c: validate_choice(c, allowed, top_k), "object_choice", CHOICE_SCHEMA
            ),
            lambda fb: fb.choose_objects(query, objs, top_k),
        )

    def parse_query(self, query: str) -> ParsedQuery:
        prompt = self.templates["query_parse"].substitute(query=query.replace('"', "'"))
        return self._or_fallback(
            "parse_query",
            lambda: self.ask(prompt, validate_parse, "query_parse", PARSE_SCHEMA),
            lambda fb: fb.parse_query(query),
        )


PLUGIN_SPECS = [
    PluginSpec(
        "openai",
        "llm",
        OpenAIConfig,
        OpenAICompatLLM,
        "OpenAI-compatible chat-completions server (OpenAI, Ollama, vLLM, llama.cpp) over HTTP",
    )
]
