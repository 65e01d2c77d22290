"""``--timeout SECONDS`` (per request) goes from ``recovlm run`` / ``recovlm bench`` through the
policy factory to the backends, whose retry budget caps it further."""

from __future__ import annotations

import random
import time

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.options import BenchOptions
from recovlm.eval.wiring import policy_options
from recovlm.eval.config import Cell
from recovlm.policies.factory import make_policy
from recovlm.vlm.base import Message
from recovlm.vlm.options import ModelOptions
from recovlm.vlm.retry import RetryPolicy
from tests.conftest_servers import Reply

runner = CliRunner()


def test_factory_passes_the_timeout_to_the_openai_backend(openai_server):
    pol = make_policy("vlm", vlm="openai:fake-model", base_url=openai_server.url + "/v1",
                      strategy="relative", task="target-reach", timeout=0.4)
    client = pol.client
    assert client.timeout == 0.4
    client.retry = RetryPolicy(max_attempts=3, sleep=lambda s: None, rng=random.Random(0))
    openai_server.push(Reply(delay_s=3.0), "in time")
    t0 = time.monotonic()
    resp = client.complete([Message.user("hi")])
    assert resp.text == "in time" and time.monotonic() - t0 < 1.5  # 3 s without the timeout
    assert resp.extra["http_attempts"] == 2


def test_factory_passes_the_timeout_to_anthropic_and_openvla(monkeypatch):
    pytest.importorskip("anthropic")
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-ant-test")
    pol = make_policy("vlm", vlm="anthropic:claude-sonnet-4-5", task="rotation", timeout=12)
    assert pol.client.timeout == 12.0
    pol = make_policy("openvla", openvla_url="http://127.0.0.1:9", task="target-reach", timeout=7)
    assert pol.client.timeout == 7.0
    assert make_policy("openvla", task="target-reach").client.timeout == 60.0  # the default
    with pytest.raises(ValueError, match="--timeout"):
        make_policy("vlm", vlm="anthropic:claude-sonnet-4-5", task="rotation", timeout=0)


def test_run_and_bench_have_a_timeout_option(monkeypatch, tmp_path):
    import recovlm.policies.factory as factory

    seen: dict = {}

    def fake_make_policy(policy_id, **options):
        seen.update(options)
        raise ValueError("stop here")

    monkeypatch.setattr(factory, "make_policy", fake_make_policy)
    res = runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--vlm", "openai:m",
                              "--timeout", "7.5", "--out", str(tmp_path / "r")])
    assert res.exit_code == 2 and "stop here" in res.output
    assert seen["model"].timeout == 7.5
    # the task-level suites take it too, and reject a non-positive one
    res = runner.invoke(app, ["run", "lego-pick", "--policy", "vlm", "--vlm", "openai:m",
                              "--base-url", "http://127.0.0.1:9/v1", "--timeout", "0",
                              "--out", str(tmp_path / "t")])
    assert res.exit_code == 2 and "--timeout must be a positive" in res.output
    assert "--timeout" in runner.invoke(app, ["bench", "--help"]).output

    def cell(policy, model):
        return Cell("target-reach", policy, "full" if model else None, model, 0, 1, "g")

    opts = BenchOptions(model=ModelOptions(timeout=9.0))
    assert policy_options(cell("vlm", "openai:gpt-4o"), opts, {})["timeout"] == 9.0
    assert policy_options(cell("openvla", None), opts, {})["timeout"] == 9.0
    assert "timeout" not in policy_options(cell("reference", None), opts, {})
    assert "timeout" not in policy_options(cell("vlm", "openai:gpt-4o"), BenchOptions(), {})
