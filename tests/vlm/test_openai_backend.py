"""The real openai SDK over real HTTP against the fake OpenAI-compatible server."""

from __future__ import annotations

import base64
import io

import pytest
from PIL import Image

from recovlm.vlm import (AuthenticationError, ImagePart, Message, ParseError, VLMError,
                         complete_structured)
from recovlm.vlm.openai_backend import OpenAIClient
from tests.conftest_servers import Reply, chat_reply, openai_error

from .conftest import SECRET, Move


@pytest.fixture
def client(openai_server, fast_retry, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    return OpenAIClient("gpt-4o", base_url=openai_server.url + "/v1", retry=fast_retry,
                        timeout=5.0)


def test_text_and_image_request_shape(client, openai_server, frame):
    openai_server.push(chat_reply("the gripper is left of the cube", prompt_tokens=1000,
                                  completion_tokens=20))
    resp = client.complete([Message.system("You control a robot."),
                            Message.user("Where is the gripper?", ImagePart(frame, "top"))])
    assert resp.text == "the gripper is left of the cube"
    assert resp.usage.input_tokens == 1000 and resp.usage.output_tokens == 20
    assert resp.cost_usd == pytest.approx((1000 * 2.5 + 20 * 10.0) / 1e6)
    assert resp.latency_s > 0 and not resp.cached
    assert len(openai_server.requests) == 1
    req = openai_server.requests[0]
    assert req.path == "/v1/chat/completions"
    assert req.headers["authorization"] == f"Bearer {SECRET}"
    assert resp.request_bytes == len(req.body)
    body = req.json
    assert body["model"] == "gpt-4o" and body["temperature"] == 0.0
    assert body["messages"][0] == {"role": "system", "content": "You control a robot."}
    parts = body["messages"][1]["content"]
    assert parts[0] == {"type": "text", "text": "Where is the gripper?"}
    url = parts[1]["image_url"]["url"]
    assert parts[1]["type"] == "image_url" and url.startswith("data:image/jpeg;base64,")
    img = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert img.size == (640, 480)
    assert "response_format" not in body


def test_schema_sent_and_parsed(client, openai_server):
    openai_server.push('{"direction": "up", "steps": 2}')
    resp = client.complete([Message.user("Which way?")], Move)
    assert resp.parsed == Move(direction="up", steps=2)
    fmt = openai_server.bodies[0]["response_format"]
    assert fmt["type"] == "json_schema"
    assert fmt["json_schema"]["name"] == "Move" and fmt["json_schema"]["strict"] is False
    assert fmt["json_schema"]["schema"] == Move.model_json_schema()


@pytest.mark.parametrize("mode,expected", [("json_object", {"type": "json_object"}),
                                           ("none", None)])
def test_structured_modes(openai_server, fast_retry, mode, expected):
    c = OpenAIClient("qwen2.5vl:7b", base_url=openai_server.url + "/v1", retry=fast_retry,
                     structured=mode)
    openai_server.push('{"direction": "up", "steps": 2}')
    assert c.complete([Message.user("Which way?")], Move).parsed.steps == 2
    assert openai_server.bodies[0].get("response_format") == expected


def test_params_override_and_drop(client, openai_server):
    client.complete([Message.user("hi")], max_tokens=50, seed=3)
    client.complete([Message.user("hi")], temperature=None)
    assert openai_server.bodies[0]["max_tokens"] == 50 and openai_server.bodies[0]["seed"] == 3
    assert "temperature" not in openai_server.bodies[1]


def test_429_retry_after_then_success(client, openai_server, sleeps):
    openai_server.push(openai_error(429, "rate limited", retry_after="2"), "done")
    resp = client.complete([Message.user("hi")])
    assert resp.text == "done" and resp.extra["http_attempts"] == 2
    assert sleeps.waits == [2.0]
    assert len(openai_server.requests) == 2


def test_500_then_success(client, openai_server, sleeps):
    openai_server.push(openai_error(500, "boom"), "done")
    assert client.complete([Message.user("hi")]).text == "done"
    assert len(sleeps.waits) == 1 and 0 <= sleeps.waits[0] <= 0.5


def test_retries_exhausted(client, openai_server, sleeps):
    openai_server.push(*[openai_error(503, "overloaded")] * 10)
    with pytest.raises(VLMError, match="after 4 attempts") as ei:
        client.complete([Message.user("hi")])
    assert not isinstance(ei.value, AuthenticationError)
    assert len(openai_server.requests) == 4 and len(sleeps.waits) == 3


def test_timeout_is_retried(openai_server, fast_retry, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    c = OpenAIClient("gpt-4o", base_url=openai_server.url + "/v1", retry=fast_retry,
                     timeout=0.3)
    openai_server.push(Reply(delay_s=3.0), "after timeout")
    assert c.complete([Message.user("hi")]).text == "after timeout"
    openai_server.push(*[Reply(delay_s=3.0)] * 4)
    with pytest.raises(VLMError, match="timed out"):
        c.complete([Message.user("hi")])


def test_401_fails_at_once_without_leaking_key(client, openai_server, sleeps):
    openai_server.push(openai_error(401, f"Incorrect API key provided: {SECRET}"))
    with pytest.raises(AuthenticationError) as ei:
        client.complete([Message.user("hi")])
    assert len(openai_server.requests) == 1 and sleeps.waits == []
    assert SECRET not in str(ei.value) and "OPENAI_API_KEY" in str(ei.value)
    assert SECRET not in repr(client)


def test_400_is_not_retried(client, openai_server):
    openai_server.push(openai_error(400, "image too large"))
    with pytest.raises(VLMError, match="image too large"):
        client.complete([Message.user("hi")])
    assert len(openai_server.requests) == 1


@pytest.mark.parametrize("bad", ["I think we should go up", '{"direction": "diagonal"}'])
def test_bad_answer_retried_once_then_parse_failure(client, openai_server, bad):
    openai_server.push(bad, bad)
    resp = complete_structured(client, [Message.user("Which way?")], Move)
    assert resp.parsed is None and resp.extra["parse_failure"]
    assert len(openai_server.requests) == 2
    second = openai_server.bodies[1]["messages"]
    assert second[-2] == {"role": "assistant", "content": bad}
    assert "could not be used" in second[-1]["content"]
    assert str(resp.extra["first_parse_error"]).split(":")[0] in second[-1]["content"]
    assert resp.usage.input_tokens == 22  # both calls counted


def test_bad_answer_then_good(client, openai_server):
    openai_server.push("```json\n{\"direction\": \"up\"}\n```", '{"direction": "up", "steps": 1}')
    resp = complete_structured(client, [Message.user("Which way?")], Move)
    assert resp.parsed == Move(direction="up", steps=1) and resp.extra["attempts"] == 2
    assert "steps" in openai_server.bodies[1]["messages"][-1]["content"]


def test_complete_raises_parse_error_with_response(client, openai_server):
    openai_server.push("nope")
    with pytest.raises(ParseError) as ei:
        client.complete([Message.user("Which way?")], Move)
    assert ei.value.text == "nope" and ei.value.response.usage.input_tokens == 11


def test_key_handling(openai_server, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    with pytest.raises(AuthenticationError, match="OPENAI_API_KEY"):
        OpenAIClient("gpt-4o")
    with pytest.raises(AuthenticationError, match="OPENAI_API_KEY"):
        OpenAIClient("gpt-4o", base_url="https://api.openai.com/v1")
    local = OpenAIClient("llava", base_url=openai_server.url + "/v1")
    local.complete([Message.user("hi")])
    assert openai_server.requests[0].headers["authorization"] == "Bearer EMPTY"


def test_openai_base_url_env(openai_server, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.setenv("OPENAI_BASE_URL", openai_server.url + "/v1")
    c = OpenAIClient("qwen2.5vl:7b")
    assert c.complete([Message.user("hi")]).text == "OK"
    assert openai_server.bodies[0]["model"] == "qwen2.5vl:7b"


def test_unknown_model_has_no_cost(openai_server, fast_retry):
    c = OpenAIClient("my-local-model", base_url=openai_server.url + "/v1", retry=fast_retry)
    assert c.complete([Message.user("hi")]).cost_usd is None


def test_images_only_in_user_messages(client, frame):
    with pytest.raises(ValueError, match="user"):
        client.complete([Message("assistant", ["x", ImagePart(frame)])])


def test_retry_budget_caps_the_request_timeout(openai_server, sleeps, monkeypatch):
    """A server that never answers in time: the whole call ends within the retry budget, not
    after max_attempts full timeouts; a per-call ``timeout`` overrides the client's."""
    import random
    import time

    from recovlm.vlm.retry import RetryPolicy

    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    policy = RetryPolicy(max_attempts=6, max_total_s=0.8, base_delay_s=0.01, max_delay_s=0.01,
                         sleep=sleeps, rng=random.Random(0))
    c = OpenAIClient("gpt-4o", base_url=openai_server.url + "/v1", retry=policy, timeout=3.0)
    openai_server.push(Reply(delay_s=5.0))
    t0 = time.monotonic()
    with pytest.raises(VLMError, match="budget"):
        c.complete([Message.user("hi")])
    took = time.monotonic() - t0
    assert took < 1.8, took  # the first attempt alone took 3 s before the cap
    assert len(openai_server.requests) == 1
    openai_server.push(Reply(delay_s=5.0), "late but fine")
    t0 = time.monotonic()
    resp = c.complete([Message.user("hi")], timeout=0.3)
    assert resp.text == "late but fine" and time.monotonic() - t0 < 1.5
    assert resp.extra["http_attempts"] == 2 and resp.extra["retry_wait_s"] > 0
    assert "timed out" in resp.extra["http_errors"][0]
    assert "timeout" not in openai_server.bodies[-1]


def test_429_then_200_is_counted(client, openai_server, sleeps):
    openai_server.push(openai_error(429, "slow down", retry_after="0.25"), "ok now")
    resp = client.complete([Message.user("hi")])
    assert resp.text == "ok now" and sleeps.waits == [0.25]
    assert resp.extra["http_attempts"] == 2 and resp.extra["retry_wait_s"] == 0.25
    assert "slow down" in resp.extra["http_errors"][0]
