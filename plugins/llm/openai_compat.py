"""LLM plugin ``openai``: any OpenAI-compatible chat-completions server, over plain HTTP.

Works with OpenAI, Ollama (``base_url: http://127.0.0.1:11434/v1``), vLLM and the llama.cpp
server; only the standard library is used (urllib). The API key is read from the environment
variable named by ``api_key_env`` and sent as a Bearer header; it is never logged or written into
an error message or an output.

Each request is retried on 5xx / 429 / timeouts / refused connections, ``max_retries`` times with
exponential backoff. Each reply is validated (valid JSON; every object answered once; a known
category; chosen ids from the list); an invalid reply gets exactly one follow-up message stating
the error, and if the second reply is invalid too the plugin raises LLMError, or, when
``fallback`` names another LLM plugin (e.g. "rules"), answers with that one (logged as a warning).
Prompts are the template files in ``prompts/`` (``string.Template``; override with ``prompts_dir``).
"""

from __future__ import annotations

import json
import logging
import os
import string
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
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


@dataclass
class OpenAIConfig:
    """Options of the OpenAI-compatible chat-completions client."""

    base_url: str = "https://api.openai.com/v1"
    """Server base URL; the client POSTs to ``{base_url}/chat/completions``."""
    model: str = "gpt-4o"
    """Model name as the server knows it (e.g. 'llama3.1:8b' for Ollama)."""
    api_key_env: str = "OPENAI_API_KEY"
    """Name of the environment variable holding the API key (unset or empty: no auth header)."""
    timeout: float = 60.0
    """Seconds to wait for one HTTP reply."""
    max_retries: int = 3
    """Extra attempts after a 5xx, 429, timeout or connection error."""
    backoff: float = 1.0
    """Seconds before the first retry; doubled for each further retry."""
    backoff_max: float = 30.0
    """Longest wait between two retries, seconds."""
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
        if not self.base_url.startswith(("http://", "https://")):
            raise ConfigError(f"llm.base_url: expected an http(s) URL, got {self.base_url!r}")
        if self.timeout <= 0 or self.max_retries < 0 or self.batch_size < 1:
            raise ConfigError("llm: timeout must be > 0, max_retries >= 0, batch_size >= 1")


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
    def _headers(self) -> dict[str, str]:
        h = {"Content-Type": "application/json", "Accept": "application/json"}
        key = os.environ.get(self.cfg.api_key_env, "") if self.cfg.api_key_env else ""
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
        """One chat completion; the reply's message content. Retries transport failures."""
        data = json.dumps(body).encode("utf-8")
        delay, last = self.cfg.backoff, ""
        attempts = self.cfg.max_retries + 1
        for attempt in range(attempts):
            req = urllib.request.Request(
                self.url, data=data, headers=self._headers(), method="POST"
            )
            try:
                with urllib.request.urlopen(req, timeout=self.cfg.timeout) as resp:
                    raw = resp.read()
                return self._content(raw)
            except urllib.error.HTTPError as exc:
                detail = exc.read()[:300].decode("utf-8", "replace").strip()
                if exc.code < 500 and exc.code != 429:
                    raise LLMError(f"{self.url}: HTTP {exc.code} {exc.reason}: {detail}") from None
                last = f"HTTP {exc.code} {exc.reason}: {detail}"
            except TimeoutError:
                last = f"no reply within {self.cfg.timeout} s"
            except (urllib.error.URLError, ConnectionError, OSError) as exc:
                reason = getattr(exc, "reason", exc)
                last = (
                    f"timed out after {self.cfg.timeout} s"
                    if isinstance(reason, TimeoutError)
                    else f"connection failed: {reason}"
                )
            if attempt + 1 < attempts:
                wait = min(delay, self.cfg.backoff_max)
                log.warning(
                    "llm %s: %s; retry %d/%d in %.1f s",
                    self.url,
                    last,
                    attempt + 1,
                    self.cfg.max_retries,
                    wait,
                )
                time.sleep(wait)
                delay *= 2
        raise LLMError(f"{self.url}: no usable reply after {attempts} attempts: {last}")

    def _content(self, raw: bytes) -> str:
        try:
            env = json.loads(raw)
            content = env["choices"][0]["message"]["content"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, IndexError, TypeError):
            raise LLMError(
                f"{self.url}: the server's reply is not a chat completion "
                f"(first bytes: {raw[:120]!r})"
            ) from None
        if not isinstance(content, str):
            raise LLMError(f"{self.url}: the reply's message content is not text")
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
            f"llm {self.cfg.model} at {self.url}: reply still invalid after one retry: {error}"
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
