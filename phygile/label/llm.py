"""A small client for OpenAI-compatible chat-completions servers (DeepSeek, vLLM, Ollama, llama.cpp).

Stdlib only (``urllib.request``). Retries 429 / 5xx / timeouts / connection errors with exponential
backoff and seeded jitter (``Retry-After`` honoured on 429, capped); fails fast on other 4xx.
``complete_json`` parses and schema-validates the reply, re-asking with a corrective message when
it is malformed, and caches valid replies on disk (one JSON file per request key, written
atomically). The API key is read from the environment at request time and never stored, cached,
logged or put into an exception message.
"""

from __future__ import annotations

import dataclasses
import email.utils
import hashlib
import http.client
import json
import logging
import os
import random
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from phygile.core.io import write_json
from phygile.core.params import check_keys
from phygile.label.schema import extract_json, validate

log = logging.getLogger(__name__)

Message = dict[str, str]
_EXCERPT_CHARS = 200
_REPLY_ECHO_CHARS = 4000
_CACHE_VERSION = 1


class LLMError(RuntimeError):
    """Base class of every error raised by :class:`ChatClient`."""


class LLMRequestError(LLMError):
    """The HTTP exchange failed: a non-retryable status, or retries exhausted.

    ``status`` is the last HTTP status (``None`` for timeouts / connection errors).
    """

    def __init__(self, message: str, status: int | None = None, attempts: int = 1) -> None:
        super().__init__(message)
        self.status = status
        self.attempts = attempts


class LLMReplyError(LLMError):
    """The model never produced a parseable, schema-valid reply; ``reasons`` lists why per attempt."""

    def __init__(self, message: str, reasons: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.reasons = list(reasons)


@dataclass(frozen=True)
class ChatConfig:
    """Connection and retry settings. ``api_key_env`` is the NAME of the env var holding the key."""

    base_url: str
    model: str
    api_key_env: str = ""
    timeout_s: float = 60.0
    max_retries: int = 4
    backoff_s: float = 1.0
    max_backoff_s: float = 30.0
    max_concurrency: int = 4
    temperature: float = 0.0
    cache_dir: str | None = None
    json_mode: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.base_url:
            raise ValueError("ChatConfig.base_url must be set")
        if not self.model:
            raise ValueError("ChatConfig.model must be set")
        if self.timeout_s <= 0:
            raise ValueError(f"ChatConfig.timeout_s must be > 0, got {self.timeout_s}")
        if self.max_retries < 0:
            raise ValueError(f"ChatConfig.max_retries must be >= 0, got {self.max_retries}")
        if self.backoff_s < 0 or self.max_backoff_s < 0:
            raise ValueError("ChatConfig.backoff_s and max_backoff_s must be >= 0")
        if self.max_concurrency < 1:
            raise ValueError(f"ChatConfig.max_concurrency must be >= 1, got {self.max_concurrency}")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> ChatConfig:
        """Build from a params mapping; unknown or missing required keys raise ``KeyError``."""
        check_keys(cls, params, "llm")
        missing = sorted(n for n in ("base_url", "model") if n not in params)
        if missing:
            raise KeyError(f"ChatConfig: missing required key(s) {missing}")
        return cls(**params)

    @property
    def url(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"


@dataclass
class ChatStats:
    """Counters for reporting: HTTP requests made, transport retries, re-asks, cache hits/writes."""

    requests: int = 0
    retries: int = 0
    reasks: int = 0
    cache_hits: int = 0
    cache_writes: int = 0
    failures: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class _Retryable(Exception):
    """Internal: one attempt failed in a way worth retrying."""

    def __init__(self, reason: str, status: int | None = None, wait_s: float | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.status = status
        self.wait_s = wait_s


def _error_body(error: urllib.error.HTTPError) -> bytes:
    try:
        return error.read() or b""
    except (OSError, http.client.HTTPException):
        return b""


def _parse_retry_after(value: str | None) -> float | None:
    """Seconds from a ``Retry-After`` header (delta-seconds or HTTP-date), or None."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - datetime.now(UTC)).total_seconds())


class ChatClient:
    """Thread-safe chat-completions client; see the module docstring for behaviour."""

    def __init__(self, cfg: ChatConfig, *, sleep: Callable[[float], None] = time.sleep) -> None:
        self.cfg = cfg
        self._sleep = sleep
        self._rng = random.Random(cfg.seed)
        self._lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(cfg.max_concurrency)
        self._stats = ChatStats()
        self._opener = urllib.request.build_opener()

    def __repr__(self) -> str:
        return f"ChatClient(model={self.cfg.model!r}, url={self.cfg.url!r}, api_key_env={self.cfg.api_key_env!r})"

    # ----- stats -------------------------------------------------------------------------------

    @property
    def stats(self) -> ChatStats:
        """A snapshot of the counters."""
        with self._lock:
            return dataclasses.replace(self._stats)

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            setattr(self._stats, name, getattr(self._stats, name) + n)

    # ----- secrets -----------------------------------------------------------------------------

    def _api_key(self) -> str | None:
        """The key from ``os.environ[cfg.api_key_env]``; None when no key is configured."""
        if not self.cfg.api_key_env:
            return None
        key = os.environ.get(self.cfg.api_key_env)
        if not key:
            raise LLMRequestError(f"environment variable {self.cfg.api_key_env!r} (ChatConfig.api_key_env) is not set")
        return key

    def _redact(self, text: str) -> str:
        """Remove the current API key from ``text`` (servers may echo headers back)."""
        key = os.environ.get(self.cfg.api_key_env) if self.cfg.api_key_env else None
        return text.replace(key, "[REDACTED]") if key else text

    def _excerpt(self, body: bytes | str) -> str:
        """A short, whitespace-collapsed, key-redacted excerpt of a server body or reply."""
        text = body.decode("utf-8", "replace") if isinstance(body, bytes) else body
        text = " ".join(self._redact(text).split())
        return text[:_EXCERPT_CHARS] + ("…" if len(text) > _EXCERPT_CHARS else "")

    # ----- HTTP --------------------------------------------------------------------------------

    def _payload(self, messages: Sequence[Message]) -> bytes:
        body: dict[str, Any] = {
            "model": self.cfg.model,
            "messages": list(messages),
            "temperature": self.cfg.temperature,
        }
        if self.cfg.json_mode:
            body["response_format"] = {"type": "json_object"}
        return json.dumps(body).encode("utf-8")

    def _attempt(self, payload: bytes) -> bytes:
        """One POST; returns the body, raises ``_Retryable`` or ``LLMRequestError``."""
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        key = self._api_key()
        if key is not None:
            headers["Authorization"] = f"Bearer {key}"
        request = urllib.request.Request(self.cfg.url, data=payload, headers=headers, method="POST")
        self._count("requests")
        try:
            with self._slots, self._opener.open(request, timeout=self.cfg.timeout_s) as response:
                return response.read()
        except urllib.error.HTTPError as e:
            status, body = e.code, self._excerpt(_error_body(e))
            if status == 429:
                raise _Retryable(
                    f"HTTP 429: {body}", status, _parse_retry_after(e.headers.get("Retry-After"))
                ) from None
            if status >= 500:
                raise _Retryable(f"HTTP {status}: {body}", status) from None
            message = f"POST {self.cfg.url} failed with HTTP {status}: {body}"
            raise LLMRequestError(self._redact(message), status) from None
        except (urllib.error.URLError, TimeoutError, ConnectionError, http.client.HTTPException) as e:
            reason = getattr(e, "reason", None) or e
            raise _Retryable(self._redact(f"{type(e).__name__}: {reason}")) from None

    def _content_of(self, body: bytes) -> str:
        """``choices[0].message.content`` of a chat-completions response body."""
        try:
            content = json.loads(body)["choices"][0]["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError) as e:
            raise LLMReplyError(
                f"malformed chat-completions response ({type(e).__name__}): {self._excerpt(body)}"
            ) from None
        if not isinstance(content, str):
            raise LLMReplyError(f"chat-completions response has no text content: {self._excerpt(body)}")
        return content

    def _backoff(self, retry: int, hint_s: float | None) -> float:
        """Delay before retry number ``retry`` (0-based): Retry-After if given, else 2^k with jitter."""
        if hint_s is not None:
            return min(hint_s, self.cfg.max_backoff_s)
        with self._lock:
            jitter = 0.5 + 0.5 * self._rng.random()
        return min(self.cfg.backoff_s * 2**retry, self.cfg.max_backoff_s) * jitter

    def complete(self, messages: Sequence[Message]) -> str:
        """POST the messages and return the reply's text, retrying transient failures."""
        payload = self._payload(messages)
        attempts = self.cfg.max_retries + 1
        for attempt in range(attempts):
            try:
                return self._content_of(self._attempt(payload))
            except LLMRequestError as e:
                self._count("failures")
                e.attempts = attempt + 1
                raise
            except _Retryable as e:
                last = e
                if attempt + 1 == attempts:
                    break
                delay = self._backoff(attempt, e.wait_s)
                log.warning(
                    "LLM request failed (%s); retry %d/%d in %.2fs",
                    e.reason,
                    attempt + 1,
                    self.cfg.max_retries,
                    delay,
                )
                self._count("retries")
                self._sleep(delay)
        self._count("failures")
        message = f"POST {self.cfg.url} failed after {attempts} attempt(s); last error: {last.reason}"
        raise LLMRequestError(self._redact(message), last.status, attempts)

    # ----- cache -------------------------------------------------------------------------------

    def cache_key(self, messages: Sequence[Message]) -> str:
        """sha256 of (model, canonical messages, temperature, json_mode)."""
        blob = json.dumps(
            [self.cfg.model, list(messages), self.cfg.temperature, self.cfg.json_mode],
            sort_keys=True,
            separators=(",", ":"),
            ensure_ascii=False,
        )
        return hashlib.sha256(blob.encode("utf-8")).hexdigest()

    def _cache_path(self, key: str) -> Path | None:
        return Path(self.cfg.cache_dir) / key[:2] / f"{key}.json" if self.cfg.cache_dir else None

    def _cache_get(self, key: str, schema: dict[str, Any]) -> dict[str, Any] | None:
        path = self._cache_path(key)
        if path is None or not path.is_file():
            return None
        try:
            with open(path, encoding="utf-8") as f:
                entry = json.load(f)
            value = entry["reply"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            log.warning("ignoring unreadable LLM cache entry %s (%s)", path, type(e).__name__)
            return None
        if not isinstance(value, dict) or validate(value, schema):
            return None  # cached under another schema: ask again
        self._count("cache_hits")
        return value

    def _cache_put(self, key: str, content: str, value: dict[str, Any]) -> None:
        path = self._cache_path(key)
        if path is None:
            return
        entry = {"version": _CACHE_VERSION, "model": self.cfg.model, "content": content, "reply": value}
        try:
            write_json(path, entry)
        except OSError as e:
            log.warning("could not write LLM cache entry %s (%s)", path, e)
            return
        self._count("cache_writes")

    # ----- JSON replies ------------------------------------------------------------------------

    def _problems(self, text: str, schema: dict[str, Any]) -> tuple[Any, list[str]]:
        try:
            value = extract_json(text)
        except ValueError as e:
            return None, [f"reply is not valid JSON ({e})"]
        problems = validate(value, schema)
        if not problems and not isinstance(value, dict):
            problems = [f"$: expected a JSON object, got {type(value).__name__}"]
        return value, problems

    @staticmethod
    def _correction(reply: str, problems: list[str], schema: dict[str, Any]) -> list[Message]:
        note = (
            "Your previous reply was rejected: "
            + "; ".join(problems[:8])
            + ". Reply again with ONLY one JSON object (no prose, no code fences) matching this JSON schema: "
            + json.dumps(schema, separators=(",", ":"))
        )
        return [{"role": "assistant", "content": reply[:_REPLY_ECHO_CHARS]}, {"role": "user", "content": note}]

    def complete_json(self, messages: Sequence[Message], schema: dict[str, Any]) -> dict[str, Any]:
        """Return the reply parsed as a JSON object valid under ``schema`` (cached on disk).

        A malformed or invalid reply is re-asked up to ``max_retries`` times with a corrective
        user message; then ``LLMReplyError`` lists the reasons.
        """
        messages = list(messages)
        key = self.cache_key(messages)
        cached = self._cache_get(key, schema)
        if cached is not None:
            return cached
        convo, reasons = messages, []
        for attempt in range(self.cfg.max_retries + 1):
            if attempt:
                self._count("reasks")
            try:
                text = self.complete(convo)
            except LLMReplyError as e:
                reasons.append(f"attempt {attempt + 1}: {e}")
                continue
            value, problems = self._problems(text, schema)
            if not problems:
                self._cache_put(key, text, value)
                return value
            reasons.append(f"attempt {attempt + 1}: " + "; ".join(problems[:8]))
            convo = messages + self._correction(text, problems, schema)
        self._count("failures")
        summary = self._redact(" | ".join(reasons))
        raise LLMReplyError(
            f"no valid JSON reply from {self.cfg.model!r} after {len(reasons)} attempt(s): {summary}",
            [self._redact(r) for r in reasons],
        )

    def map_json(self, batch: Sequence[Sequence[Message]], schema: dict[str, Any]) -> list[dict[str, Any] | Exception]:
        """``complete_json`` over many conversations with at most ``max_concurrency`` in flight.

        Results are in input order; a failed item's slot holds its exception (nothing is raised).
        """
        if not batch:
            return []
        workers = min(self.cfg.max_concurrency, len(batch))
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="llm") as pool:
            futures = [pool.submit(self.complete_json, messages, schema) for messages in batch]
            results: list[dict[str, Any] | Exception] = []
            for future in futures:
                error = future.exception()
                results.append(error if isinstance(error, Exception) else future.result())
            return results
