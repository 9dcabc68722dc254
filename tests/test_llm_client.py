"""ChatClient against a scripted fake OpenAI-compatible server on 127.0.0.1 (no external network)."""

from __future__ import annotations

import json
import logging
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fake_llm import FakeLLM, Reply, isolate_env, label, serve

from phygile.label.llm import ChatClient, ChatConfig, LLMReplyError, LLMRequestError
from phygile.label.schema import extract_json, validate
from phygile.label.taxonomy import LABEL_SCHEMA

SECRET = "sk-test-5f1c9a7e0d2b4c68-never-leak"
KEY_ENV = "PHYGILE_TEST_LLM_KEY"
MESSAGES = [{"role": "system", "content": "Label motion difficulty."}, {"role": "user", "content": "a person walks"}]


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch: pytest.MonkeyPatch) -> None:
    isolate_env(monkeypatch, KEY_ENV, SECRET)


@pytest.fixture
def server() -> Iterator[FakeLLM]:
    with serve() as fake:
        yield fake


def make_client(fake: FakeLLM, tmp_path: Path, **overrides: Any) -> ChatClient:
    params: dict[str, Any] = {
        "base_url": fake.url,
        "model": "test-model",
        "api_key_env": KEY_ENV,
        "timeout_s": 5.0,
        "max_retries": 3,
        "backoff_s": 0.01,
        "max_backoff_s": 0.05,
        "cache_dir": str(tmp_path / "cache"),
    }
    params.update(overrides)
    return ChatClient(ChatConfig.from_params(params))


def cache_text(tmp_path: Path) -> str:
    return "".join(p.read_text() for p in (tmp_path / "cache").rglob("*") if p.is_file())


# ----- happy path and wire format ------------------------------------------------------------


def test_success_sends_openai_request(server: FakeLLM, tmp_path: Path) -> None:
    client = make_client(server, tmp_path)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA) == json.loads(label())
    (req,) = server.requests
    assert req["path"] == "/v1/chat/completions"
    assert req["json"] == {"model": "test-model", "messages": MESSAGES, "temperature": 0.0}
    assert client.stats.as_dict() == {
        "requests": 1,
        "retries": 0,
        "reasks": 0,
        "cache_hits": 0,
        "cache_writes": 1,
        "failures": 0,
        "skipped": 0,
    }


def test_json_mode_and_plain_complete(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(content="hello there")]
    client = make_client(server, tmp_path, json_mode=True, temperature=0.7)
    assert client.complete(MESSAGES) == "hello there"
    body = server.requests[0]["json"]
    assert body["response_format"] == {"type": "json_object"}
    assert body["temperature"] == 0.7


def test_fenced_reply_in_prose_is_accepted(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(content=f"Sure! Here is the label:\n```json\n{label(5, 'run')}\n```\nHope it helps.")]
    assert make_client(server, tmp_path).complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 5


# ----- transport retries -----------------------------------------------------------------------


def test_429_with_retry_after_then_success(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(status=429, headers={"Retry-After": "0"})]
    client = make_client(server, tmp_path)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    assert len(server.requests) == 2
    assert client.stats.retries == 1


def test_retry_after_is_capped(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(status=429, headers={"Retry-After": "3600"})]
    sleeps: list[float] = []
    cfg = make_client(server, tmp_path, max_backoff_s=0.02).cfg
    client = ChatClient(cfg, sleep=sleeps.append)
    client.complete(MESSAGES)
    assert sleeps == [0.02]


def test_500_then_success(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(status=500), Reply(status=502)]
    client = make_client(server, tmp_path)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["primary_action"] == "walk"
    assert len(server.requests) == 3
    assert client.stats.retries == 2


def test_5xx_exhausted_raises_with_status(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(status=503)
    client = make_client(server, tmp_path, max_retries=2)
    with pytest.raises(LLMRequestError, match=r"after 3 attempt\(s\).*HTTP 503") as info:
        client.complete(MESSAGES)
    assert info.value.status == 503
    assert len(server.requests) == 3


def test_timeout_then_success(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(delay_s=0.8)]
    client = make_client(server, tmp_path, timeout_s=0.3)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    assert len(server.requests) == 2
    assert client.stats.retries == 1


def test_all_attempts_time_out(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(delay_s=0.8)
    client = make_client(server, tmp_path, timeout_s=0.3, max_retries=1)
    start = time.monotonic()
    with pytest.raises(LLMRequestError, match=r"after 2 attempt\(s\).*timed out") as info:
        client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert time.monotonic() - start < 3.0
    assert info.value.status is None
    assert info.value.attempts == 2
    assert len(server.requests) == 2


def test_connection_refused_is_retried_then_fails(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = ChatConfig(base_url=f"http://127.0.0.1:{port}", model="m", max_retries=2, backoff_s=0.01)
    client = ChatClient(cfg)
    with pytest.raises(LLMRequestError, match=r"after 3 attempt"):
        client.complete(MESSAGES)
    assert client.stats.requests == 3


def test_401_fails_fast_without_retries(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(status=401, raw_body='{"error": {"message": "Authentication Fails (bad api key)"}}')
    client = make_client(server, tmp_path)
    with pytest.raises(LLMRequestError, match=r"HTTP 401: .*Authentication Fails") as info:
        client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert info.value.status == 401
    assert len(server.requests) == 1
    assert client.stats.retries == 0


def test_missing_key_env_fails_before_any_request(server: FakeLLM, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(KEY_ENV)
    with pytest.raises(LLMRequestError, match=KEY_ENV):
        make_client(server, tmp_path).complete(MESSAGES)
    assert server.requests == []


def test_local_server_without_key_sends_no_authorization(server: FakeLLM, tmp_path: Path) -> None:
    make_client(server, tmp_path, api_key_env="").complete(MESSAGES)
    assert "Authorization" not in server.requests[0]["headers"]


# ----- reply validation and re-asks ------------------------------------------------------------


def test_malformed_json_then_valid(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(content='I think {"level": 3, "primary_action": ')]
    client = make_client(server, tmp_path)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    assert client.stats.reasks == 1
    second = server.requests[1]["json"]["messages"]
    assert second[: len(MESSAGES)] == MESSAGES
    assert second[-2]["role"] == "assistant" and second[-1]["role"] == "user"
    assert "not valid JSON" in second[-1]["content"]


def test_malformed_envelope_then_valid(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(raw_body="<html>gateway hiccup</html>")]
    client = make_client(server, tmp_path)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    assert len(server.requests) == 2


def test_schema_invalid_then_valid(server: FakeLLM, tmp_path: Path) -> None:
    server.script = [Reply(content=label(level=15))]
    client = make_client(server, tmp_path)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    correction = server.requests[1]["json"]["messages"][-1]["content"]
    assert "$.level" in correction and "maximum 12" in correction


def test_persistent_invalid_raises_reply_error_and_caches_nothing(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(content=label(level=15))
    client = make_client(server, tmp_path, max_retries=2)
    with pytest.raises(LLMReplyError, match=r"\$\.level") as info:
        client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert len(info.value.reasons) == 3
    assert len(server.requests) == 3
    assert cache_text(tmp_path) == ""


# ----- cache -----------------------------------------------------------------------------------


def test_cache_hit_makes_no_request(server: FakeLLM, tmp_path: Path) -> None:
    client = make_client(server, tmp_path)
    first = client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert client.complete_json(MESSAGES, LABEL_SCHEMA) == first
    assert len(server.requests) == 1
    assert client.stats.cache_hits == 1
    # persists across clients; a different temperature is a different key
    assert make_client(server, tmp_path).complete_json(MESSAGES, LABEL_SCHEMA) == first
    assert len(server.requests) == 1
    make_client(server, tmp_path, temperature=0.5).complete_json(MESSAGES, LABEL_SCHEMA)
    assert len(server.requests) == 2
    files = list((tmp_path / "cache").rglob("*.json"))
    assert len(files) == 2 and all(f.stem.startswith(f.parent.name) for f in files)


def test_corrupt_cache_entry_is_a_miss(server: FakeLLM, tmp_path: Path) -> None:
    client = make_client(server, tmp_path)
    client.complete_json(MESSAGES, LABEL_SCHEMA)
    (path,) = (tmp_path / "cache").rglob("*.json")
    path.write_text("{truncated")
    assert client.complete_json(MESSAGES, LABEL_SCHEMA)["level"] == 3
    assert len(server.requests) == 2
    assert json.loads(path.read_text())["reply"]["level"] == 3


# ----- secrets ---------------------------------------------------------------------------------


def test_api_key_never_leaks(server: FakeLLM, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    client = make_client(server, tmp_path, max_retries=1)
    client.complete_json(MESSAGES, LABEL_SCHEMA)
    assert server.requests[0]["headers"]["Authorization"] == f"Bearer {SECRET}"
    assert SECRET not in cache_text(tmp_path)
    assert SECRET not in repr(client) and SECRET not in repr(client.cfg)

    errors: list[BaseException] = []
    echo = f'{{"error": "invalid key {SECRET}"}}'
    for reply in (Reply(status=401, raw_body=echo), Reply(status=500, raw_body=echo)):
        server.script, server.default = [reply], reply
        with pytest.raises(LLMRequestError) as info:
            client.complete(MESSAGES)
        errors.append(info.value)
    server.default = Reply(content=f"no label, but here is {SECRET}")
    with pytest.raises(LLMReplyError) as reply_info:
        client.complete_json([{"role": "user", "content": "other"}], LABEL_SCHEMA)
    errors.append(reply_info.value)
    for error in errors:
        assert SECRET not in " ".join(getattr(error, "reasons", []))
        chained: BaseException | None = error
        while chained is not None:  # the error and everything chained to it
            assert SECRET not in str(chained) and SECRET not in repr(chained)
            chained = chained.__cause__ or chained.__context__
    assert "[REDACTED]" in str(errors[0])
    assert SECRET not in caplog.text
    assert SECRET not in cache_text(tmp_path)


# ----- batches ---------------------------------------------------------------------------------


def echo_action(request: dict[str, Any]) -> str:
    action = request["messages"][0]["content"]
    return label(level=15 if action.startswith("bad") else 2, action=action)


def test_map_json_bounded_concurrency_and_order(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(content=echo_action, delay_s=0.15)
    client = make_client(server, tmp_path, max_concurrency=3)
    batch = [[{"role": "user", "content": f"clip{i}"}] for i in range(9)]
    results = client.map_json(batch, LABEL_SCHEMA)
    assert [r["primary_action"] for r in results] == [f"clip{i}" for i in range(9)]
    assert 2 <= server.max_in_flight <= 3
    assert client.map_json([], LABEL_SCHEMA) == []


def test_map_json_returns_per_item_exceptions(server: FakeLLM, tmp_path: Path) -> None:
    server.default = Reply(content=echo_action)
    client = make_client(server, tmp_path, max_retries=1, max_concurrency=2)
    batch = [[{"role": "user", "content": name}] for name in ("ok0", "bad1", "ok2", "bad3")]
    results = client.map_json(batch, LABEL_SCHEMA)
    assert isinstance(results[1], LLMReplyError) and isinstance(results[3], LLMReplyError)
    assert results[0]["primary_action"] == "ok0" and results[2]["primary_action"] == "ok2"


# ----- config ----------------------------------------------------------------------------------


def test_config_from_params() -> None:
    cfg = ChatConfig.from_params({"base_url": "http://127.0.0.1:1", "model": "m", "json_mode": True})
    assert cfg.json_mode and cfg.max_retries == 4 and cfg.timeout_s == 60 and cfg.max_concurrency == 4
    with pytest.raises(KeyError, match="temprature"):
        ChatConfig.from_params({"base_url": "http://x", "model": "m", "temprature": 0.1})
    with pytest.raises(KeyError, match="model"):
        ChatConfig.from_params({"base_url": "http://x"})
    with pytest.raises(ValueError, match="max_concurrency"):
        ChatConfig(base_url="http://x", model="m", max_concurrency=0)


# ----- schema subset ---------------------------------------------------------------------------


def test_validate_paths_and_bool_is_not_integer() -> None:
    good = json.loads(label())
    assert validate(good, LABEL_SCHEMA) == []
    assert validate({**good, "level": True}, LABEL_SCHEMA) == ["$.level: expected integer, got boolean"]
    assert validate({**good, "level": 3.0}, LABEL_SCHEMA) == ["$.level: expected integer, got number"]
    errors = validate({"level": 0, "primary_action": "", "components": ["a", 2]}, LABEL_SCHEMA)
    assert errors == [
        "$: missing required property 'rationale'",
        "$.level: 0 is less than the minimum 1",
        "$.primary_action: string shorter than minLength 1",
        "$.components[1]: expected string, got integer",
    ]
    assert validate({**good, "subdimensions": {"balance": 1.5}}, LABEL_SCHEMA) == [
        "$.subdimensions.balance: 1.5 is greater than the maximum 1"
    ]
    assert validate(True, {"enum": [1, "a"]}) == ["$: True is not one of [1, 'a']"]
    assert validate("a", {"enum": [1, "a"]}) == []
    with pytest.raises(ValueError, match="pattern"):
        validate("a", {"type": "string", "pattern": "a+"})


def test_extract_json_variants() -> None:
    obj = {"level": 2, "note": "braces } { in a string"}
    text = json.dumps(obj)
    assert extract_json(text) == obj
    assert extract_json(f"```json\n{text}\n```") == obj
    assert extract_json(f"```\n{text}\n```") == obj
    assert extract_json(f"The answer {{is}} below.\n{text}\nThanks!") == obj
    for bad in ("", "no json here", '{"level": 2', "{'level': 2}", '{"x": NaN}'):
        with pytest.raises(ValueError):
            extract_json(bad)
