"""A small client for OpenAI-compatible chat-completions servers (DeepSeek, vLLM, Ollama, llama.cpp).

Stdlib only (``urllib.request``). Retries 429 / 5xx / timeouts / connection errors with exponential
backoff and seeded jitter (``Retry-After`` honoured on 429, capped); fails fast on other 4xx.
``complete_json`` parses and schema-validates the reply, re-asking with a corrective message when
it is malformed, and caches valid replies on disk (one JSON file per request key, written
atomically). The API key is read from the environment at request time and never stored, cached,
logged or put into an exception message.

Bounds (all in :class:`ChatConfig`):

* one HTTP request (connect, headers and body, however slowly they trickle in) is cut off after
  ``request_deadline_s`` of wall time; ``timeout_s`` still bounds each socket operation;
* a reply body over ``max_reply_bytes`` is refused (by ``Content-Length`` or while reading);
* one item (one ``complete_json`` call: transport retries and re-asks together) makes at most
  ``max_requests_per_item`` HTTP requests;
* after ``max_consecutive_failures`` failed items in a row the client's circuit breaker opens: every
  later item fails at once with :class:`LLMCircuitOpenError`, without calling the server.

Redirects are never followed (a 3xx fails the item, so the key is never sent to another host and no
redirected reply is cached), the key is redacted from reply text before it is validated or cached,
and the cache key includes ``base_url``.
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
import socket
import threading
import time
import urllib.error
import urllib.parse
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
_ERROR_BODY_BYTES = 64 * 1024
_READ_CHUNK = 64 * 1024
_CACHE_VERSION = 2
_REDACTED = "[REDACTED]"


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


class LLMCircuitOpenError(LLMError):
    """The circuit breaker is open: too many consecutive items failed, so the server is not called."""


class LLMReplyError(LLMError):
    """The model never produced a parseable, schema-valid reply; ``reasons`` lists why per attempt."""

    def __init__(self, message: str, reasons: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.reasons = list(reasons)


@dataclass(frozen=True)
class ChatConfig:
    """Connection, retry and bound settings. ``api_key_env`` is the NAME of the env var holding the key.

    ``request_deadline_s``: wall-time limit of one HTTP request (> 0). ``max_reply_bytes``: largest reply
    body accepted (>= 1). ``max_requests_per_item``: HTTP requests one item may make, retries and re-asks
    together (>= 1). ``max_consecutive_failures``: failed items in a row that open the circuit breaker
    (>= 0, 0 = never). ``max_fallback_fraction``: the largest fraction of a stage's items that may fall
    back to the offline labeler before the stage fails (in [0, 1]; enforced by the labeling backend).
    """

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
    request_deadline_s: float = 120.0
    max_reply_bytes: int = 1_048_576
    max_requests_per_item: int = 6
    max_consecutive_failures: int = 10
    max_fallback_fraction: float = 0.2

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
        self._check_bounds()

    def _check_bounds(self) -> None:
        if not self.request_deadline_s > 0:
            raise ValueError(f"ChatConfig.request_deadline_s must be > 0, got {self.request_deadline_s}")
        if self.max_reply_bytes < 1:
            raise ValueError(f"ChatConfig.max_reply_bytes must be >= 1, got {self.max_reply_bytes}")
        if self.max_requests_per_item < 1:
            raise ValueError(f"ChatConfig.max_requests_per_item must be >= 1, got {self.max_requests_per_item}")
        if self.max_consecutive_failures < 0:
            raise ValueError(f"ChatConfig.max_consecutive_failures must be >= 0, got {self.max_consecutive_failures}")
        if not 0.0 <= self.max_fallback_fraction <= 1.0:
            raise ValueError(f"ChatConfig.max_fallback_fraction must be in [0, 1], got {self.max_fallback_fraction}")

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
    """Counters for reporting: HTTP requests made, transport retries, re-asks, cache hits/writes, failures."""

    requests: int = 0
    retries: int = 0
    reasks: int = 0
    cache_hits: int = 0
    cache_writes: int = 0
    failures: int = 0
    skipped: int = 0  # items failed at once by the open circuit breaker (no request made)

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class _Retryable(Exception):
    """Internal: one attempt failed in a way worth retrying."""

    def __init__(self, reason: str, status: int | None = None, wait_s: float | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.status = status
        self.wait_s = wait_s


class _Budget:
    """The HTTP requests one item may still make (``max_requests_per_item``), shared by retries and re-asks."""

    def __init__(self, requests: int) -> None:
        self.left = requests

    def take(self) -> bool:
        """Use one request; False when none is left."""
        if self.left <= 0:
            return False
        self.left -= 1
        return True


class _Watchdog:
    """Shuts the sockets of one request down when its deadline passes, waking any read blocked on them."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.fired = False
        self._lock = threading.Lock()
        self._sockets: list[socket.socket] = []
        self._timer = threading.Timer(seconds, self._fire)
        self._timer.daemon = True
        self._start = 0.0

    def __enter__(self) -> _Watchdog:
        self._start = time.monotonic()
        self._timer.start()
        return self

    @property
    def expired(self) -> bool:
        """The deadline has passed, whether or not the timer thread has fired yet (the socket timeout, set to
        the same deadline, can win that race: its error is then reported as the deadline's)."""
        return self.fired or time.monotonic() - self._start >= self.seconds

    def __exit__(self, *exc: object) -> None:
        self._timer.cancel()

    def attach(self, sock: socket.socket) -> None:
        with self._lock:
            self._sockets.append(sock)
            fired = self.fired
        if fired:
            _shutdown(sock)

    def _fire(self) -> None:
        with self._lock:
            self.fired = True
            sockets = list(self._sockets)
        for sock in sockets:
            _shutdown(sock)


def _shutdown(sock: socket.socket) -> None:
    try:  # the plain-socket method, also for an SSLSocket: the TLS object is left to the reading thread
        socket.socket.shutdown(sock, socket.SHUT_RDWR)
    except OSError:
        pass


class _Request(urllib.request.Request):
    """A request that carries the watchdog its connection registers its socket with."""

    watchdog: _Watchdog | None = None


def _watched(http_class: Callable[..., http.client.HTTPConnection], req: urllib.request.Request
             ) -> Callable[..., http.client.HTTPConnection]:
    """A connection factory whose connections register their socket with ``req.watchdog`` once connected."""

    def make(host: str, **kwargs: Any) -> http.client.HTTPConnection:
        conn = http_class(host, **kwargs)
        connect = conn.connect

        def connect_and_register() -> None:
            connect()
            watchdog = getattr(req, "watchdog", None)
            if watchdog is not None and conn.sock is not None:
                watchdog.attach(conn.sock)

        conn.connect = connect_and_register  # type: ignore[method-assign]
        return conn

    return make


class _WatchedHTTPHandler(urllib.request.HTTPHandler):
    def do_open(self, http_class: Any, req: urllib.request.Request, **kwargs: Any) -> http.client.HTTPResponse:
        return super().do_open(_watched(http_class, req), req, **kwargs)


class _WatchedHTTPSHandler(urllib.request.HTTPSHandler):
    def do_open(self, http_class: Any, req: urllib.request.Request, **kwargs: Any) -> http.client.HTTPResponse:
        return super().do_open(_watched(http_class, req), req, **kwargs)


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """Follow no redirect: the 3xx surfaces as an ``HTTPError`` (the key is never sent elsewhere)."""

    def redirect_request(self, *args: Any, **kwargs: Any) -> None:
        return None


def _origin(url: str) -> str:
    """``scheme://host[:port]`` of a URL (no user info, path or query)."""
    parts = urllib.parse.urlsplit(url)
    host = parts.hostname or "?"
    try:
        port = parts.port
    except ValueError:
        port = None
    return f"{parts.scheme or '?'}://{host}" + (f":{port}" if port else "")


def _error_body(error: urllib.error.HTTPError) -> bytes:
    try:
        return error.read(_ERROR_BODY_BYTES) or b""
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
        self._opener = urllib.request.build_opener(_NoRedirect(), _WatchedHTTPHandler(), _WatchedHTTPSHandler())
        self._failed_in_row = 0
        self._breaker_reason: str | None = None  # set once the circuit breaker opens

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
        return text.replace(key, _REDACTED) if key else text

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

    def _request(self, payload: bytes) -> _Request:
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        key = self._api_key()
        if key is not None:
            headers["Authorization"] = f"Bearer {key}"
        return _Request(self.cfg.url, data=payload, headers=headers, method="POST")

    def _too_big(self, size: int | str) -> LLMRequestError:
        return LLMRequestError(
            f"POST {self.cfg.url}: reply of {size} bytes exceeds ChatConfig.max_reply_bytes = {self.cfg.max_reply_bytes}"
        )

    def _read_body(self, response: http.client.HTTPResponse) -> bytes:
        """The response body, refused once it is over ``max_reply_bytes``."""
        cap = self.cfg.max_reply_bytes
        length = (response.headers.get("Content-Length") or "").strip()
        if length.isdigit() and int(length) > cap:
            raise self._too_big(length)
        chunks, size = [], 0
        while chunk := response.read(_READ_CHUNK):
            size += len(chunk)
            if size > cap:
                raise self._too_big(f"more than {cap}")
            chunks.append(chunk)
        return b"".join(chunks)

    def _deadline_error(self) -> _Retryable:
        return _Retryable(f"request cut off after ChatConfig.request_deadline_s = {self.cfg.request_deadline_s}s")

    def _http_error(self, e: urllib.error.HTTPError) -> Exception:
        """The ``_Retryable`` or ``LLMRequestError`` for an HTTP error status (redirects included)."""
        status, body = e.code, self._excerpt(_error_body(e))
        if status == 429:
            return _Retryable(f"HTTP 429: {body}", status, _parse_retry_after(e.headers.get("Retry-After")))
        if status >= 500:
            return _Retryable(f"HTTP {status}: {body}", status)
        if 300 <= status < 400:
            target = _origin(e.headers.get("Location") or "")
            message = (f"POST {self.cfg.url} answered with a redirect (HTTP {status}) to {target}; redirects are "
                       "never followed (the API key is not sent elsewhere): set base_url to the final address")
            return LLMRequestError(self._redact(message), status)
        return LLMRequestError(self._redact(f"POST {self.cfg.url} failed with HTTP {status}: {body}"), status)

    def _attempt(self, payload: bytes) -> bytes:
        """One POST; returns the body, raises ``_Retryable`` or ``LLMRequestError``."""
        request = self._request(payload)
        self._count("requests")
        with self._slots, _Watchdog(self.cfg.request_deadline_s) as watchdog:
            request.watchdog = watchdog
            try:
                with self._opener.open(request, timeout=min(self.cfg.timeout_s, self.cfg.request_deadline_s)) as r:
                    body = self._read_body(r)
            except urllib.error.HTTPError as e:
                if watchdog.fired:
                    raise self._deadline_error() from None
                raise self._http_error(e) from None
            except (OSError, http.client.HTTPException) as e:  # URLError, timeouts, resets, cut-off reads
                if watchdog.expired:  # also when the socket timeout (= the deadline) beat the watchdog's timer
                    raise self._deadline_error() from None
                reason = getattr(e, "reason", None) or e
                raise _Retryable(self._redact(f"{type(e).__name__}: {reason}")) from None
            if watchdog.fired:  # a close-delimited body may have been cut short
                raise self._deadline_error()
            return body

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
        return self._redact(content)

    def _backoff(self, retry: int, hint_s: float | None) -> float:
        """Delay before retry number ``retry`` (0-based): Retry-After if given, else 2^k with jitter."""
        if hint_s is not None:
            return min(hint_s, self.cfg.max_backoff_s)
        with self._lock:
            jitter = 0.5 + 0.5 * self._rng.random()
        return min(self.cfg.backoff_s * 2**retry, self.cfg.max_backoff_s) * jitter

    def complete(self, messages: Sequence[Message], *, budget: _Budget | None = None) -> str:
        """POST the messages and return the reply's text (key redacted), retrying transient failures.

        At most ``max_retries + 1`` attempts, and no more than ``budget`` (default: a fresh
        ``max_requests_per_item``) has left.
        """
        budget = budget or _Budget(self.cfg.max_requests_per_item)
        payload = self._payload(messages)
        attempts, last = 0, None
        while attempts <= self.cfg.max_retries and budget.take():
            if last is not None:
                self._pause(attempts - 1, last)
            attempts += 1
            try:
                return self._content_of(self._attempt(payload))
            except LLMRequestError as e:
                self._count("failures")
                e.attempts = attempts
                raise
            except _Retryable as e:
                last = e
        self._count("failures")
        if last is None:
            raise LLMRequestError(f"POST {self.cfg.url}: no request left (ChatConfig.max_requests_per_item = "
                                  f"{self.cfg.max_requests_per_item})", None, 0)
        message = f"POST {self.cfg.url} failed after {attempts} attempt(s); last error: {last.reason}"
        if budget.left == 0 and attempts < self.cfg.max_retries + 1:
            message += f" (ChatConfig.max_requests_per_item = {self.cfg.max_requests_per_item} used up)"
        raise LLMRequestError(self._redact(message), last.status, attempts)

    def _pause(self, retry: int, error: _Retryable) -> None:
        """Log, count and sleep the backoff before retry number ``retry`` (0-based)."""
        delay = self._backoff(retry, error.wait_s)
        log.warning("LLM request failed (%s); retry %d/%d in %.2fs", error.reason, retry + 1, self.cfg.max_retries,
                    delay)
        self._count("retries")
        self._sleep(delay)

    # ----- cache -------------------------------------------------------------------------------

    def cache_key(self, messages: Sequence[Message]) -> str:
        """sha256 of (base_url without trailing slash, model, canonical messages, temperature, json_mode)."""
        blob = json.dumps(
            [self.cfg.base_url.rstrip("/"), self.cfg.model, list(messages), self.cfg.temperature, self.cfg.json_mode],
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

    # ----- circuit breaker ---------------------------------------------------------------------

    def _check_breaker(self) -> None:
        """Raise ``LLMCircuitOpenError`` (no request) once the breaker is open."""
        with self._lock:
            reason = self._breaker_reason
            if reason is not None:
                self._stats.skipped += 1
        if reason is not None:
            raise LLMCircuitOpenError(reason)

    def _record_item(self, error: LLMError | None) -> None:
        """Count a finished item; the ``max_consecutive_failures``-th failure in a row opens the breaker."""
        limit = self.cfg.max_consecutive_failures
        with self._lock:
            self._failed_in_row = 0 if error is None else self._failed_in_row + 1
            opens = error is not None and limit > 0 and self._failed_in_row >= limit and self._breaker_reason is None
            if opens:
                self._breaker_reason = self._redact(
                    f"circuit breaker open: {self._failed_in_row} consecutive items failed "
                    f"(ChatConfig.max_consecutive_failures = {limit}), so {self.cfg.url} is no longer called; "
                    f"last error: {type(error).__name__}: {error}"
                )[:1000]
        if opens:
            log.warning("LLM %s", self._breaker_reason)

    # ----- items ------------------------------------------------------------------------------

    def complete_json(self, messages: Sequence[Message], schema: dict[str, Any]) -> dict[str, Any]:
        """Return the reply parsed as a JSON object valid under ``schema`` (cached on disk).

        A malformed or invalid reply is re-asked up to ``max_retries`` times with a corrective user message,
        within ``max_requests_per_item`` HTTP requests in all; then ``LLMReplyError`` lists the reasons.
        Raises ``LLMCircuitOpenError`` without a request once the circuit breaker is open (a cached reply is
        still returned).
        """
        messages = list(messages)
        key = self.cache_key(messages)
        cached = self._cache_get(key, schema)
        if cached is not None:
            return cached
        self._check_breaker()
        try:
            value, text = self._ask_json(messages, schema)
        except LLMError as e:
            self._record_item(e)
            raise
        self._record_item(None)
        self._cache_put(key, text, value)
        return value

    def _ask_json(self, messages: list[Message], schema: dict[str, Any]) -> tuple[dict[str, Any], str]:
        """(valid value, reply text), re-asking on invalid replies within one item's request budget."""
        budget = _Budget(self.cfg.max_requests_per_item)
        convo, reasons = messages, []
        for attempt in range(self.cfg.max_retries + 1):
            if budget.left <= 0:
                reasons.append(f"ChatConfig.max_requests_per_item = {self.cfg.max_requests_per_item} used up")
                break
            if attempt:
                self._count("reasks")
            try:
                text = self.complete(convo, budget=budget)
            except LLMReplyError as e:
                reasons.append(f"attempt {attempt + 1}: {e}")
                continue
            value, problems = self._problems(text, schema)
            if not problems:
                return value, text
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
