"""OpenVLA REST client against a fake deploy.py server."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from recovlm.policies.openvla_client import (OpenVLAClient, OpenVLAError, json_numpy_default,
                                             json_numpy_hook)
from recovlm.vlm.base import VLMError
from recovlm.vlm.retry import RetryPolicy
from tests.conftest_servers import Reply, json_numpy_decode, json_numpy_encode


@pytest.fixture
def waits() -> list[float]:
    return []


@pytest.fixture
def client(openvla_server, waits):
    policy = RetryPolicy(max_attempts=3, sleep=waits.append, rng=random.Random(0))
    with OpenVLAClient(openvla_server.url, retry=policy, timeout=5.0) as c:
        yield c


@pytest.fixture
def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)


@pytest.mark.parametrize("arr", [
    np.arange(12, dtype=np.uint8).reshape(2, 2, 3),
    np.linspace(-1, 1, 7),
    np.array([[1.5, 2.5]], dtype=np.float32),
    np.float32(3.25),  # a numpy scalar (np.float64 is a float and stays a JSON number)
])
def test_json_numpy_round_trip(arr):
    text = json.dumps({"a": arr}, default=json_numpy_default)
    d = json.loads(text)["a"]
    assert set(d) == {"__numpy__", "dtype", "shape"}
    back = json.loads(text, object_hook=json_numpy_hook)["a"]
    assert np.array_equal(np.asarray(back), np.asarray(arr))
    assert np.asarray(back).dtype == np.asarray(arr).dtype
    # the independent encoder of the test helpers agrees byte for byte
    assert d == json_numpy_encode({"a": np.asarray(arr)})["a"]


def test_json_numpy_format_matches_package():
    d = json_numpy_default(np.zeros((2, 3), np.uint8))
    assert d["dtype"] == "|u1" and d["shape"] == [2, 3]
    assert json_numpy_default(np.zeros(2, "<f8"))["dtype"] == "<f8"


def test_good_reply_and_request(client, openvla_server, image):
    action = client.act(image, "pick up the red block")
    assert action.shape == (7,) and action.dtype == np.float64
    assert np.allclose(action, [0.01, -0.02, 0.03, 0.0, 0.0, 0.1, 1.0])
    body = json_numpy_decode(openvla_server.bodies[0])
    assert openvla_server.requests[0].path == "/act"
    assert np.array_equal(body["image"], image) and body["image"].dtype == np.uint8
    assert body["instruction"] == "pick up the red block"
    assert body["unnorm_key"] == "bridge_orig"
    assert client.last_request_bytes == len(openvla_server.requests[0].body)
    client.act(image, "x", unnorm_key="fractal20220817_data")
    assert openvla_server.bodies[1]["unnorm_key"] == "fractal20220817_data"


@pytest.mark.parametrize("reply", [
    Reply(body=json_numpy_encode(np.arange(7, dtype=np.float32))),  # deploy.py's patched json
    Reply(body=json.dumps(json.dumps(json_numpy_encode(np.arange(7.0))))),  # double encoded
    Reply(body=[[0, 1, 2, 3, 4, 5, 6]]),
    Reply(body={"action": [0, 1, 2, 3, 4, 5, 6]}),
])
def test_reply_forms(client, openvla_server, image, reply):
    openvla_server.push(reply)
    assert np.allclose(client.act(image, "go"), np.arange(7))


def test_error_reply(client, openvla_server, image):
    openvla_server.default = "error"
    with pytest.raises(OpenVLAError, match="error"):
        client.act(image, "go")
    # a 200 that is no action is retried like a 5xx (the server may come back), then it is
    # an outage: never an action
    assert len(openvla_server.requests) == 3


def test_one_bad_200_then_an_action_is_the_action(client, openvla_server, image):
    openvla_server.push(Reply(body={"status": "warming up"}))
    assert np.allclose(client.act(image, "go"), [0.01, -0.02, 0.03, 0.0, 0.0, 0.1, 1.0])
    assert len(openvla_server.requests) == 2


@pytest.mark.parametrize("body,match", [
    ([1, 2, 3], "7 numbers"),
    ([[1] * 7, [2] * 7], "7 numbers"),
    (["a"] * 7, "non-numbers"),
    ([1, 2, 3, 4, 5, 6, None], "non-"),
    ({"foo": 1}, "not an action"),
])
def test_bad_replies(client, openvla_server, image, body, match):
    openvla_server.default = Reply(body=body)
    with pytest.raises(OpenVLAError, match=match):
        client.act(image, "go")


def test_not_json(client, openvla_server, image):
    openvla_server.default = Reply(body="<html>oops</html>")
    with pytest.raises(OpenVLAError, match="not JSON"):
        client.act(image, "go")


def test_bad_inputs(client):
    with pytest.raises(ValueError, match="HxWx3"):
        client.act(np.zeros((4, 4), np.uint8), "go")
    with pytest.raises(ValueError, match="uint8"):
        client.act(np.zeros((4, 4, 3), np.float32), "go")
    with pytest.raises(ValueError, match="instruction"):
        client.act(np.zeros((4, 4, 3), np.uint8), " ")


def test_retries_server_errors(client, openvla_server, image, waits):
    openvla_server.push(Reply(503, "busy", headers={"Retry-After": "1"}), Reply(500, "x"))
    assert client.act(image, "go").shape == (7,)
    assert len(openvla_server.requests) == 3 and waits[0] == 1.0
    openvla_server.push(*[Reply(500, "x")] * 3)
    with pytest.raises(VLMError, match="after 3 attempts"):
        client.act(image, "go")


def test_timeout_and_unreachable(openvla_server, image):
    waits: list[float] = []
    policy = RetryPolicy(max_attempts=2, sleep=waits.append)
    c = OpenVLAClient(openvla_server.url, retry=policy, timeout=0.2)
    openvla_server.push(Reply(delay_s=2.0), Reply(delay_s=2.0))
    with pytest.raises(VLMError, match="timed out"):
        c.act(image, "go")
    dead = OpenVLAClient("http://127.0.0.1:9", retry=policy, timeout=0.5)
    with pytest.raises(VLMError, match="connection"):
        dead.act(image, "go")


def test_double_encoded_request(openvla_server, image):
    c = OpenVLAClient(openvla_server.url, double_encode=True)
    c.act(image, "go")
    body = openvla_server.bodies[0]
    assert list(body) == ["encoded"]
    inner = json_numpy_decode(json.loads(body["encoded"]))
    assert np.array_equal(inner["image"], image)
