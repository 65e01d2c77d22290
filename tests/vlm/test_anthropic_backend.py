"""The real anthropic SDK over real HTTP against the fake Messages endpoint."""

from __future__ import annotations

import pytest

pytest.importorskip("anthropic")

from recovlm.vlm import (AuthenticationError, ImagePart, Message, VLMError,  # noqa: E402
                         complete_structured, make_client)
from recovlm.vlm.anthropic_backend import AnthropicClient  # noqa: E402
from tests.conftest_servers import anthropic_error, anthropic_reply  # noqa: E402

from .conftest import Move  # noqa: E402

KEY = "sk-ant-test-SECRET123"


@pytest.fixture
def client(anthropic_server, fast_retry, monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", KEY)
    return AnthropicClient("claude-sonnet-4-5", base_url=anthropic_server.url,
                           retry=fast_retry, timeout=5.0)


def test_request_shape_with_image_and_system(client, anthropic_server, frame):
    anthropic_server.push(anthropic_reply("left of the cube", input_tokens=1000,
                                          output_tokens=10))
    resp = client.complete([Message.system("You control a robot."),
                            Message.user("Where?", ImagePart(frame))])
    assert resp.text == "left of the cube"
    assert resp.usage.input_tokens == 1000 and resp.usage.output_tokens == 10
    assert resp.cost_usd == pytest.approx((1000 * 3 + 10 * 15) / 1e6)
    req = anthropic_server.requests[0]
    assert req.path == "/v1/messages"
    # SDK versions differ in how the key travels (x-api-key, or a bearer token)
    assert KEY in (req.headers.get("x-api-key"), req.headers.get("authorization", "")[7:])
    assert resp.request_bytes == len(req.body)
    body = req.json
    assert body["system"] == "You control a robot."
    assert body["max_tokens"] == 1024 and "temperature" not in body
    blocks = body["messages"][0]["content"]
    assert blocks[0] == {"type": "text", "text": "Where?"}
    assert blocks[1]["type"] == "image"
    assert blocks[1]["source"]["type"] == "base64"
    assert blocks[1]["source"]["media_type"] == "image/jpeg"
    assert len(blocks[1]["source"]["data"]) > 1000
    assert "tools" not in body


def test_schema_via_forced_tool(client, anthropic_server):
    anthropic_server.push(anthropic_reply("Thinking...", tool_input={"direction": "up",
                                                                     "steps": 3},
                                          tool_name="Move"))
    resp = client.complete([Message.user("Which way?")], Move)
    assert resp.parsed == Move(direction="up", steps=3)
    assert resp.extra["preamble"] == "Thinking..."
    body = anthropic_server.bodies[0]
    assert body["tools"][0]["name"] == "Move"
    assert body["tools"][0]["input_schema"] == Move.model_json_schema()
    assert body["tool_choice"] == {"type": "tool", "name": "Move"}


def test_schema_via_json_text(anthropic_server, fast_retry, monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", KEY)
    c = AnthropicClient("claude-sonnet-4-5", base_url=anthropic_server.url, retry=fast_retry,
                        structured="json")
    anthropic_server.push('Here: {"direction": "down", "steps": 1}')
    assert c.complete([Message.user("Which way?")], Move).parsed.direction == "down"
    assert "tools" not in anthropic_server.bodies[0]


def test_parse_retry_keeps_alternating_turns(client, anthropic_server):
    anthropic_server.push("no json", anthropic_reply(tool_input={"direction": "up",
                                                                 "steps": 1}))
    resp = complete_structured(client, [Message.user("a"), Message.user("b")], Move)
    assert resp.parsed.steps == 1
    roles = [m["role"] for m in anthropic_server.bodies[1]["messages"]]
    assert roles == ["user", "assistant", "user"]


def test_sampling_params_reach_the_wire(client, anthropic_server):
    client.complete([Message.user("hi")], temperature=0.0, max_tokens=50)
    body = anthropic_server.bodies[0]
    assert body["temperature"] == 0.0 and body["max_tokens"] == 50


def test_retry_then_auth(client, anthropic_server, sleeps):
    anthropic_server.push(anthropic_error(429, retry_after="1"), anthropic_error(529), "ok")
    assert client.complete([Message.user("hi")]).text == "ok"
    assert sleeps.waits[0] == 1.0 and len(anthropic_server.requests) == 3
    anthropic_server.push(anthropic_error(401, f"invalid x-api-key {KEY}"))
    with pytest.raises(AuthenticationError) as ei:
        client.complete([Message.user("hi")])
    assert KEY not in str(ei.value) and "ANTHROPIC_API_KEY" in str(ei.value)
    assert len(anthropic_server.requests) == 4


def test_exhausted(client, anthropic_server):
    anthropic_server.push(*[anthropic_error(500)] * 5)
    with pytest.raises(VLMError, match="after 4 attempts"):
        client.complete([Message.user("hi")])


def test_missing_key(monkeypatch):
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    with pytest.raises(AuthenticationError, match="ANTHROPIC_API_KEY"):
        make_client("anthropic:claude-sonnet-4-5")


def test_retry_budget_caps_the_request_timeout(anthropic_server, sleeps, monkeypatch):
    import random
    import time

    from recovlm.vlm.retry import RetryPolicy
    from tests.conftest_servers import Reply

    monkeypatch.setenv("ANTHROPIC_API_KEY", KEY)
    policy = RetryPolicy(max_attempts=6, max_total_s=0.8, base_delay_s=0.01, max_delay_s=0.01,
                         sleep=sleeps, rng=random.Random(0))
    c = AnthropicClient("claude-sonnet-4-5", base_url=anthropic_server.url, retry=policy,
                        timeout=3.0)
    anthropic_server.push(Reply(delay_s=5.0))
    t0 = time.monotonic()
    with pytest.raises(VLMError, match="budget"):
        c.complete([Message.user("hi")])
    assert time.monotonic() - t0 < 1.8
    assert len(anthropic_server.requests) == 1
    anthropic_server.push(anthropic_error(429, "slow down", retry_after="0"), anthropic_reply("ok"))
    resp = c.complete([Message.user("hi")])
    assert resp.text == "ok" and resp.extra["http_attempts"] == 2
    assert "timeout" not in anthropic_server.bodies[-1]
