"""Hardening of the LLM path (issue #14): redirects, key echoes, the cache key, time / size / request
bounds, the circuit breaker and the stage's fallback-fraction guard. Local fake servers on 127.0.0.1 only."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from fake_llm import FakeLLM, Reply, isolate_env, label, serve

import phygile.label.llm as llm_module
from phygile.data.motion import Caption, MotionClip, write_motions
from phygile.label.backends import LLMFallbackError, make_backend
from phygile.label.llm import ChatClient, ChatConfig, LLMCircuitOpenError, LLMError, LLMReplyError, LLMRequestError
from phygile.label.stage import run_label
from phygile.label.taxonomy import LABEL_SCHEMA

SECRET = "sk-hardening-7d3e91b04c2a-never-leak"
KEY_ENV = "PHYGILE_TEST_HARDENING_KEY"
MESSAGES = [{"role": "system", "content": "Label motion difficulty."}, {"role": "user", "content": "a person walks"}]
CAPTIONS = [f"a person walks forward {i}" for i in range(10)]


@pytest.fixture(autouse=True)
def _env(monkeypatch: pytest.MonkeyPatch) -> None:
    isolate_env(monkeypatch, KEY_ENV, SECRET)


@pytest.fixture
def server() -> Iterator[FakeLLM]:
    with serve() as fake:
        yield fake


@pytest.fixture
def other() -> Iterator[FakeLLM]:
    """A second server: another origin (port) on the loopback interface."""
    with serve() as fake:
        yield fake


def llm_params(url: str, tmp_path: Path, **overrides: Any) -> dict[str, Any]:
    params: dict[str, Any] = {
        "base_url": url, "model": "test-model", "api_key_env": KEY_ENV, "timeout_s": 2.0, "max_retries": 2,
        "backoff_s": 0.01, "max_backoff_s": 0.02, "max_concurrency": 1, "cache_dir": str(tmp_path / "cache"),
    }
    return {**params, **overrides}


def make_client(url: str, tmp_path: Path, **overrides: Any) -> ChatClient:
    return ChatClient(ChatConfig.from_params(llm_params(url, tmp_path, **overrides)))


def cache_text(tmp_path: Path) -> str:
    return "".join(p.read_text() for p in (tmp_path / "cache").rglob("*") if p.is_file())


def refused_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----- defect 2: the API key never reaches another host ----------------------------------------


@pytest.mark.parametrize("status", [301, 302, 303, 307, 308])
def test_redirect_to_another_host_is_refused(server: FakeLLM, other: FakeLLM, tmp_path: Path, status: int) -> None:
    server.default = Reply(status=status, headers={"Location": f"{other.url}/chat/completions"})
    client = make_client(server.url, tmp_path)
    with pytest.raises(LLMRequestError, match=rf"redirect.*{status}") as info:
        client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert info.value.status == status
    assert other.requests == []  # neither the key nor the prompt went there
    assert len(server.requests) == 1  # not retried
    assert cache_text(tmp_path) == ""


def test_key_echoed_in_reply_is_redacted_before_validation_and_cache(server: FakeLLM, tmp_path: Path) -> None:
    echo = json.dumps({"level": 3, "primary_action": f"walk {SECRET}", "components": [SECRET],
                       "rationale": f"your header was Bearer {SECRET}"})
    server.default = Reply(content=echo)
    client = make_client(server.url, tmp_path)
    value = client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert SECRET not in json.dumps(value)
    assert value["rationale"] == "your header was Bearer [REDACTED]"
    assert SECRET not in cache_text(tmp_path) and "[REDACTED]" in cache_text(tmp_path)
    assert SECRET not in client.complete(MESSAGES)


def test_cache_key_includes_base_url(server: FakeLLM, other: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(content=label(3, "walk"))
    other.default = Reply(content=label(7, "jump"))
    assert make_client(server.url, tmp_path).complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    assert make_client(other.url, tmp_path).complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 7
    assert len(other.requests) == 1  # another server: another cache entry, not the first server's reply
    assert make_client(server.url + "/", tmp_path).complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    assert len(server.requests) == 1  # the same server (trailing slash aside): a cache hit


# ----- defect 3: time, size and request bounds -------------------------------------------------


def test_trickling_reply_is_cut_at_the_request_deadline(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(trickle_s=0.05)  # ~150 bytes: ~7 s, and every socket read succeeds within timeout_s
    client = make_client(server.url, tmp_path, timeout_s=1.0, request_deadline_s=0.4, max_requests_per_item=2)
    start = time.monotonic()
    with pytest.raises(LLMRequestError, match=r"after 2 attempt\(s\).*request_deadline_s") as info:
        client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert time.monotonic() - start < 3.0  # 2 x 0.4 s; unbounded: 2 x ~7 s
    assert info.value.status is None and len(server.requests) == 2


def test_slow_headers_are_cut_at_the_request_deadline(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(delay_s=3.0)
    client = make_client(server.url, tmp_path, timeout_s=5.0, request_deadline_s=0.3, max_requests_per_item=1)
    start = time.monotonic()
    with pytest.raises(LLMRequestError, match="request_deadline_s"):
        client.complete(MESSAGES)
    assert time.monotonic() - start < 2.0  # unbounded: 3 s


def test_deadline_is_named_when_the_socket_timeout_wins_the_race(server: FakeLLM, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The socket timeout is min(timeout_s, request_deadline_s): it can fire before the watchdog's timer
    thread. Simulated deterministically with a timer that never fires: the error still names the deadline."""
    monkeypatch.setattr(llm_module._Watchdog, "_fire", lambda self: None)
    server.default = Reply(delay_s=2.0)
    client = make_client(server.url, tmp_path, timeout_s=0.3, request_deadline_s=0.3, max_requests_per_item=1)
    with pytest.raises(LLMRequestError, match="request_deadline_s"):
        client.complete(MESSAGES)


@pytest.mark.parametrize("send_length", [True, False])
def test_oversized_reply_is_rejected(server: FakeLLM, tmp_path: Path, send_length: bool) -> None:
    big = json.dumps({"level": 3, "primary_action": "walk", "components": [], "rationale": "x" * 300_000})
    server.default = Reply(content=big, send_length=send_length)
    client = make_client(server.url, tmp_path, max_reply_bytes=100_000)
    with pytest.raises(LLMRequestError, match="max_reply_bytes"):
        client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert len(server.requests) == 1  # not retried: the same server would send the same reply
    assert cache_text(tmp_path) == ""
    server.default = Reply()
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3  # a normal reply is far below the cap


def test_retries_and_reasks_share_one_request_budget(server: FakeLLM, tmp_path: Path) -> None:
    # every completion takes 4 transport retries and then gets an invalid reply: unbounded, 5 x 5 = 25 requests
    cycle = [Reply(status=503)] * 4 + [Reply(content=label(level=15))]
    server.script = cycle * 5
    client = make_client(server.url, tmp_path, max_retries=4)
    assert client.cfg.max_requests_per_item == 6
    with pytest.raises(LLMError, match="max_requests_per_item"):
        client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert len(server.requests) == 6 == client.stats.requests


def test_request_budget_caps_transport_retries(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(status=500)
    client = make_client(server.url, tmp_path, max_retries=4, max_requests_per_item=2)
    with pytest.raises(LLMRequestError, match=r"after 2 attempt\(s\)"):
        client.complete(MESSAGES)
    assert len(server.requests) == 2


def test_circuit_breaker_stops_calling_a_hanging_server(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(delay_s=2.0)
    client = make_client(server.url, tmp_path, timeout_s=0.2, max_requests_per_item=1, max_consecutive_failures=3)
    batch = [[{"role": "user", "content": f"clip {i}"}] for i in range(20)]
    start = time.monotonic()
    results = client.map_json(batch, LABEL_SCHEMA)
    assert time.monotonic() - start < 3.0  # 3 x 0.2 s; without the breaker: 20 x 0.2 s
    assert len(server.requests) == 3
    assert all(isinstance(r, LLMRequestError) for r in results[:3])
    assert all(isinstance(r, LLMCircuitOpenError) for r in results[3:])
    assert "3 consecutive" in str(results[-1]) and "timed out" in str(results[-1])
    assert client.stats.skipped == 17


def test_circuit_breaker_resets_on_success(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(status=500), Reply(status=500), Reply()] * 4
    client = make_client(server.url, tmp_path, max_requests_per_item=1, max_consecutive_failures=3)
    batch = [[{"role": "user", "content": f"clip {i}"}] for i in range(12)]
    results = client.map_json(batch, LABEL_SCHEMA)
    assert [isinstance(r, dict) for r in results] == [False, False, True] * 4
    assert len(server.requests) == 12 and client.stats.skipped == 0


def test_config_validates_the_new_bounds() -> None:
    cfg = ChatConfig(base_url="http://127.0.0.1:1", model="m")
    assert (cfg.request_deadline_s, cfg.max_reply_bytes, cfg.max_requests_per_item) == (120.0, 1_048_576, 6)
    assert (cfg.max_consecutive_failures, cfg.max_fallback_fraction) == (10, 0.2)
    for bad in ({"request_deadline_s": 0}, {"max_reply_bytes": 0}, {"max_requests_per_item": 0},
                {"max_consecutive_failures": -1}, {"max_fallback_fraction": 1.5}, {"max_fallback_fraction": -0.1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ChatConfig(base_url="http://127.0.0.1:1", model="m", **bad)


# ----- defect 4: a systemic failure fails the stage --------------------------------------------


@pytest.fixture
def motions(tmp_path: Path) -> Path:
    t = 31
    clips = [MotionClip(f"c{i}", 30.0, np.tile([0, 0, 0.79], (t, 1)), np.tile([1.0, 0, 0, 0], (t, 1)),
                        np.zeros((t, 29)), "test", [Caption(text)]) for i, text in enumerate(CAPTIONS)]
    path = tmp_path / "motions.parquet"
    write_motions(path, clips)
    return path


def stage_params(url: str, tmp_path: Path, **llm: Any) -> dict[str, Any]:
    return {"backend": "llm", "exclude_levels": [11, 12],
            "llm": llm_params(url, tmp_path, timeout_s=0.3, max_requests_per_item=2, **llm)}


@pytest.mark.parametrize("case", ["no_key", "http_401", "server_down", "server_hangs"])
def test_systemic_llm_failure_fails_the_label_stage(case: str, server: FakeLLM, tmp_path: Path, motions: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    url = server.url
    if case == "no_key":
        monkeypatch.delenv(KEY_ENV)
    elif case == "http_401":
        server.default = Reply(status=401, raw_body=f'{{"error": "bad key {SECRET}"}}')
    elif case == "server_down":
        url = f"http://127.0.0.1:{refused_port()}/v1"
    else:
        server.default = Reply(delay_s=2.0)
    out = tmp_path / "difficulty.parquet"
    start = time.monotonic()
    with pytest.raises(LLMFallbackError, match=r"10 of 10 .*max_fallback_fraction = 0\.2") as info:
        run_label(stage_params(url, tmp_path, max_consecutive_failures=2), motions, None, out)
    assert time.monotonic() - start < 4.0  # unbounded: 10 items x 3 requests x 0.3 s, and more
    assert not out.exists()  # no half-trusted artifact for DVC to cache
    assert SECRET not in str(info.value)
    assert len(server.requests) <= 2 * 2  # the breaker opened after 2 failed items of <= 2 requests each


def test_fallbacks_below_the_fraction_pass_and_are_counted(server: FakeLLM, tmp_path: Path, motions: Path) -> None:
    def reply(request: dict[str, Any]) -> str:
        return "not json" if "forward 4" in request["messages"][1]["content"] else label(2, "walk")

    server.default = Reply(content=reply)
    out = tmp_path / "difficulty.parquet"
    metrics = run_label(stage_params(server.url, tmp_path), motions, None, out)
    assert metrics["fallbacks"] == 1 and metrics["clips"] == 10  # 10 % <= 20 %
    rows = {r["clip_id"]: r for r in pq.read_table(out).to_pylist()}
    assert rows["c4"]["backend"] == "offline" and rows["c0"]["backend"] == "llm:test-model"
    with pytest.raises(LLMFallbackError, match="1 of 10"):
        run_label(stage_params(server.url, tmp_path / "again", max_fallback_fraction=0.05), motions, None, out)


def test_failing_human_set_fails_the_stage_before_writing(server: FakeLLM, tmp_path: Path, motions: Path) -> None:
    def reply(request: dict[str, Any]) -> str:
        return "not json" if "jumps" in request["messages"][1]["content"] else label(2, "walk")

    human = tmp_path / "human.csv"
    human.write_text("text,level\na person jumps high,7\nsomeone jumps twice,7\na person walks,2\n")
    server.default = Reply(content=reply)
    out = tmp_path / "difficulty.parquet"
    params = {**stage_params(server.url, tmp_path), "human_eval": {"human_x": str(human)}}
    with pytest.raises(LLMFallbackError, match=r"label \(human_x\): 2 of 3"):
        run_label(params, motions, None, out)
    assert not out.exists()


def test_key_echoed_by_the_server_never_reaches_difficulty_parquet(server: FakeLLM, tmp_path: Path,
                                                                    motions: Path) -> None:
    server.default = Reply(content=json.dumps({"level": 4, "primary_action": "walk", "components": ["walk"],
                                               "rationale": f"Authorization: Bearer {SECRET}"}))
    out = tmp_path / "difficulty.parquet"
    metrics = run_label(stage_params(server.url, tmp_path), motions, None, out)
    assert metrics["fallbacks"] == 0
    rows = pq.read_table(out).to_pylist()
    assert SECRET not in json.dumps(rows) and SECRET.encode() not in out.read_bytes()
    assert rows[0]["rationale"] == "Authorization: Bearer [REDACTED]"
    assert SECRET not in cache_text(tmp_path)


def test_tags_fail_on_systemic_llm_failure(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(status=401)
    backend = make_backend({"backend": "llm", "llm": llm_params(server.url, tmp_path)})
    with pytest.raises(LLMFallbackError, match=r"tags: 3 of 3"):
        backend.tags_many([(f"c{i}", [text]) for i, text in enumerate(CAPTIONS[:3])])
    server.default = Reply(content=json.dumps({"tags": ["walk"]}))
    assert backend.tags_many([("c0", ["a person walks"])]) == [["walk"]]


def test_offline_label_stage_is_unaffected(tmp_path: Path, motions: Path) -> None:
    metrics = run_label({"backend": "offline", "exclude_levels": [11, 12]}, motions, None, tmp_path / "d.parquet")
    assert metrics["backend"] == "offline" and metrics["fallbacks"] == 0 and "llm_stats" not in metrics


def test_reply_error_alone_is_not_a_request_error(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(content="no json")
    with pytest.raises(LLMReplyError):
        make_client(server.url, tmp_path, max_requests_per_item=3).complete_json(MESSAGES, LABEL_SCHEMA)
    assert len(server.requests) == 3
