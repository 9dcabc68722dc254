"""A scripted fake OpenAI-compatible chat-completions server on 127.0.0.1, shared by the LLM tests."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


def label(level: int = 3, action: str = "walk") -> str:
    return json.dumps({"level": level, "primary_action": action, "components": [action], "rationale": "basic gait"})


@dataclass
class Reply:
    """One scripted response; ``content`` may be a function of the request's JSON body."""

    status: int = 200
    content: str | Callable[[dict[str, Any]], str] = field(default_factory=label)
    raw_body: str | None = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    trickle_s: float = 0.0  # > 0: send the body one byte at a time, this long apart
    send_length: bool = True  # False: no Content-Length (the body ends when the connection closes)


class FakeLLM:
    """Scripted replies (then ``default``), recorded requests, and a max-in-flight counter."""

    def __init__(self) -> None:
        self.script: list[Reply] = []
        self.default = Reply()
        self.requests: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        self.in_flight = 0
        self.max_in_flight = 0
        self.url = ""

    def next_reply(self, record: dict[str, Any]) -> Reply:
        with self.lock:
            self.requests.append(record)
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
            return self.script.pop(0) if self.script else self.default

    def done(self) -> None:
        with self.lock:
            self.in_flight -= 1

    def body_of(self, reply: Reply, request: dict[str, Any]) -> bytes:
        if reply.raw_body is not None:
            return reply.raw_body.encode()
        if reply.status != 200:
            return json.dumps({"error": {"message": f"scripted {reply.status}"}}).encode()
        content = reply.content(request) if callable(reply.content) else reply.content
        return json.dumps({"choices": [{"index": 0, "message": {"role": "assistant", "content": content}}]}).encode()


def make_handler(fake: FakeLLM) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            length = int(self.headers.get("Content-Length", "0"))
            self.respond(json.loads(self.rfile.read(length) or b"null"))

        def do_GET(self) -> None:  # where urllib's default opener sends a redirected POST
            self.respond(None)

        def respond(self, body: Any) -> None:
            reply = fake.next_reply({"path": self.path, "method": self.command, "headers": dict(self.headers),
                                     "json": body})
            try:
                time.sleep(reply.delay_s)
                payload = fake.body_of(reply, body or {})
                self.send_response(reply.status)
                self.send_header("Content-Type", "application/json")
                if reply.send_length:
                    self.send_header("Content-Length", str(len(payload)))
                for name, value in reply.headers.items():
                    self.send_header(name, value)
                self.end_headers()
                self.write_body(payload, reply.trickle_s)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the client timed out and went away
            finally:
                fake.done()

        def write_body(self, payload: bytes, trickle_s: float) -> None:
            if trickle_s <= 0:
                self.wfile.write(payload)
                return
            for i in range(len(payload)):
                self.wfile.write(payload[i : i + 1])
                self.wfile.flush()
                time.sleep(trickle_s)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    return Handler


@contextmanager
def serve() -> Iterator[FakeLLM]:
    """Run a FakeLLM on an ephemeral loopback port for the duration of the block."""
    fake = FakeLLM()
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), make_handler(fake))
    httpd.daemon_threads = True
    fake.url = f"http://127.0.0.1:{httpd.server_address[1]}/v1"
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield fake
    finally:
        httpd.shutdown()
        httpd.server_close()


PROXY_VARS = ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY")


def isolate_env(monkeypatch, key_env: str, secret: str) -> None:
    """No proxy between the client and the loopback fake server; the test key in ``key_env``."""
    for name in PROXY_VARS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv(key_env, secret)
