"""VLMPolicy against the fake OpenAI-compatible server: the real openai SDK over real HTTP."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.runner import run_episode
from recovlm.policies.factory import make_policy
from recovlm.policies.vlm_policy import VLMPolicy
from recovlm.tasks import make_task
from recovlm.vlm import ScriptedClient, make_client

from .fake_vlm import all_text, answer, image_count, schema_name


def fast(server):
    """The fake server writes headers and body separately; without TCP_NODELAY each reply
    waits ~40 ms for a delayed ACK. Same behaviour, faster tests."""
    server._httpd.RequestHandlerClass.disable_nagle_algorithm = True
    return server


@pytest.fixture
def server(openai_server):
    openai_server.default = answer
    return fast(openai_server)


@pytest.fixture(scope="module")
def tasks():
    made = {}

    def get(ve):
        if ve not in made:
            made[ve] = make_task("target-reach", key_visual_elements=ve)
        return made[ve]

    yield get
    for t in made.values():
        t.close()


def first_step(server, tasks, strategy):
    client = make_client("openai:test-model", base_url=server.url + "/v1")
    policy = VLMPolicy(client, strategy, "target-reach")
    task = tasks(policy.visual_elements)
    obs = task.reset(7)
    policy.reset(task, 7)
    decision = policy.act(obs)
    return policy, task, decision, server.bodies


def test_original_one_continuous_query(server, tasks):
    _, task, d, bodies = first_step(server, tasks, "recovlm_original")
    assert len(bodies) == 1 and len(d.queries) == 1
    assert schema_name(bodies[0]) == "ContinuousMove"
    assert set(bodies[0]["response_format"]["json_schema"]["schema"]["properties"]) >= {"dx", "dy", "dz"}
    assert image_count(bodies[0]) == 1
    assert d.action is None and d.move_m == (0.03, -0.05, 0.01)
    assert "How to move" in all_text(bodies[0]) and "red square" not in all_text(bodies[0])
    assert task.enabled_elements == ("goal_area",)
    q = d.queries[0]
    assert q["input_tokens"] == 11 and q["output_tokens"] == 7 and q["request_bytes"] > 10_000
    assert q["parsed"]["dx"] == 0.03 and q["parse_failure"] is False and q["latency_s"] > 0
    json.dumps(d.queries)  # JSON-able


def test_relative_one_discrete_query(server, tasks):
    _, _, d, bodies = first_step(server, tasks, "recovlm_relative")
    assert len(bodies) == 1 and image_count(bodies[0]) == 1
    enum = bodies[0]["response_format"]["json_schema"]["schema"]["properties"]["action"]["enum"]
    assert enum == ["up", "down", "forward", "backward", "stop"]
    assert d.action == "forward" and "relative position" in all_text(bodies[0])


@pytest.mark.parametrize("strategy", ["recovlm_decomposed", "recovlm_full"])
def test_decomposed_detector_then_per_axis_corrections(server, tasks, strategy):
    policy, task, d, bodies = first_step(server, tasks, strategy)
    assert [schema_name(b) for b in bodies] == [None, "Axis_up_down", "Axis_forward_backward"]
    assert [q["kind"] for q in d.queries] == ["detector", "correction", "correction"]
    assert all(image_count(b) == 1 for b in bodies)
    detector_answer = d.queries[0]["answer"]
    assert all(detector_answer in all_text(b) for b in bodies[1:])  # the analysis is passed on
    # up/down is 'large' off, forward/backward 'small': the larger offset wins
    assert d.action == "up" and d.info["chosen_axis"] == "up/down"
    full = strategy == "recovlm_full"
    assert policy.visual_elements is (True if full else policy.visual_elements)
    assert ("red square" in all_text(bodies[0])) == full
    assert ("Key visual elements" in all_text(bodies[0])) == full
    assert (set(task.enabled_elements) == {"goal_area", "target_marker"}) == full


def test_malformed_answer_retried_once_then_stop(server, tasks):
    server.push("not json at all", '{"action": "sideways"}')
    policy, task, d, bodies = first_step(server, tasks, "recovlm_relative")
    assert len(bodies) == 2  # one retry
    assert d.action == "stop"
    q = d.queries[0]
    assert q["parse_failure"] is True and q["attempts"] == 2 and q["parse_error"]
    assert q["input_tokens"] == 22  # both calls counted
    # the runner counts it as a parse failure of the episode
    server.push("nope", "still nope")
    ep = run_episode(task, policy, 7)
    assert ep["parse_failures"] == 1 and ep["n_steps"] == 1 and ep["stopped_early"]


def test_axis_combination_rule_round_robin_and_stop():
    task = make_task("target-reach", key_visual_elements=("goal_area",))
    try:
        def axis_answer(up, fwd):
            return ['{"action": "%s", "offset": "small"}' % up,
                    '{"action": "%s", "offset": "small"}' % fwd]

        client = ScriptedClient([*axis_answer("up", "forward"), *axis_answer("up", "forward"),
                                 *axis_answer("aligned", "backward"),
                                 *axis_answer("aligned", "aligned")])
        policy = VLMPolicy(client, "recovlm_relative+axes", "target-reach")
        obs = task.reset(1)
        policy.reset(task, 1)
        actions = [policy.act(obs).action for _ in range(4)]
        assert actions == ["up", "forward", "backward", "stop"]  # ties alternate
        assert len(client.calls) == 8 and all(c.schema is not None for c in client.calls)
    finally:
        task.close()


def test_task_with_wrong_elements_is_refused():
    task = make_task("target-reach", key_visual_elements=True)
    try:
        policy = VLMPolicy(ScriptedClient(), "recovlm_relative", "target-reach")
        with pytest.raises(ValueError, match="key_visual_elements"):
            policy.reset(task, 0)
    finally:
        task.close()


def test_factory_errors():
    with pytest.raises(ValueError, match="--vlm"):
        make_policy("vlm", strategy="recovlm_full")
    with pytest.raises(ValueError, match="unknown prompt strategy"):
        make_policy("vlm", strategy="fancy", vlm="openai:x", base_url="http://127.0.0.1:9/v1")
    with pytest.raises(ValueError, match="needs --cache"):
        make_policy("vlm", vlm="openai:x", base_url="http://127.0.0.1:9/v1", cache_mode="replay")


# ----------------------------------------------------------------- CLI end to end
def run_cli(*args):
    return CliRunner().invoke(app, ["run", "target-reach", *args])


def read_episode(out):
    return json.loads((out / "episodes.jsonl").read_text().splitlines()[0])


@pytest.mark.parametrize("strategy", ["recovlm_original", "recovlm_relative", "recovlm_decomposed",
                                      "recovlm_full", "original", "relative", "full"])
def test_cli_run_then_replay_without_server(openai_server, tmp_path, strategy):
    openai_server.default = answer
    fast(openai_server)
    url = openai_server.url + "/v1"
    cache = tmp_path / "cache.sqlite"
    common = ["--policy", "vlm", "--strategy", strategy, "--vlm", "openai:test", "--base-url", url,
              "--episodes", "1", "--seed", "3", "--cache", str(cache), "--no-frames"]
    res = run_cli(*common, "--out", str(tmp_path / "live"))
    assert res.exit_code == 0, res.output
    live = read_episode(tmp_path / "live")
    n_requests = len(openai_server.requests)
    assert n_requests > 0 and live["strategy"] == strategy and live["model"] == "openai:test"
    per_step = {"recovlm_original": 1, "recovlm_relative": 1, "recovlm_decomposed": 3,
                "recovlm_full": 3, "original": 1, "relative": 1, "full": 4}[strategy]
    assert all(len(s["queries"]) == per_step for s in live["steps"])
    if strategy in ("relative", "full"):  # the paper's loop: every step, to the step limit
        assert live["n_steps"] == 20 and not live["stopped_early"]
        assert all(s["decision"]["actions"] is not None for s in live["steps"])
    openai_server.close()  # no server from here on
    res = run_cli(*common, "--cache-mode", "replay", "--out", str(tmp_path / "replay"))
    assert res.exit_code == 0, res.output
    replay = read_episode(tmp_path / "replay")
    assert len(openai_server.requests) == n_requests
    assert replay["metrics"] == live["metrics"]
    assert [s["action"] for s in replay["steps"]] == [s["action"] for s in live["steps"]]
    assert [s["decision"]["actions"] for s in replay["steps"]] == \
        [s["decision"]["actions"] for s in live["steps"]]
    assert [s["decision"]["move_m"] for s in replay["steps"]] == \
        [s["decision"]["move_m"] for s in live["steps"]]
    assert all(q["cached"] for s in replay["steps"] for q in s["queries"])
    assert not any("policy error" in e for e in replay["events"])  # a cache miss would show here
    assert replay["events"] == live["events"]
    summary = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert summary["strategy"] == strategy


def test_cli_vlm_errors(tmp_path, monkeypatch):
    res = run_cli("--policy", "vlm", "--strategy", "recovlm_full", "--out", str(tmp_path / "a"))
    assert res.exit_code == 2 and "--vlm" in res.output
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    res = run_cli("--policy", "vlm", "--vlm", "openai:gpt-4o", "--out", str(tmp_path / "b"))
    assert res.exit_code != 0 and "OPENAI_API_KEY" in res.output


def test_query_log_shows_http_retries(server, tasks):
    """A 429-then-200 is visible per query: http_attempts, the wait and what the server said;
    the requests of a structured retry add up."""
    from tests.conftest_servers import openai_error

    server.push(openai_error(429, "slow down", retry_after="0.05"))
    _, _, d, bodies = first_step(server, tasks, "recovlm_relative")
    q = d.queries[0]
    assert len(bodies) == 2 and d.action == "forward"
    assert q["attempts"] == 1 and q["http_attempts"] == 2
    assert q["retry_wait_s"] == pytest.approx(0.05) and "slow down" in q["http_errors"][0]
    server.push("not json at all", openai_error(503, "busy", retry_after="0"))
    _, _, d, _ = first_step(server, tasks, "recovlm_relative")
    q = d.queries[0]
    assert q["attempts"] == 2 and q["http_attempts"] == 3 and len(q["http_errors"]) == 1
    _, _, d, _ = first_step(server, tasks, "recovlm_decomposed")
    assert all(q["http_attempts"] == 1 and q["http_errors"] == [] for q in d.queries)
    json.dumps(d.queries)


def test_query_log_http_attempts_cached_and_unknown(tmp_path):
    from recovlm.vlm.cache import CachedClient, ResponseCache

    scripted = ScriptedClient(['{"analysis": "x", "action": "forward"}'] * 2)
    policy = VLMPolicy(scripted, "recovlm_relative", "target-reach")
    task = make_task("target-reach", key_visual_elements=policy.visual_elements)
    try:
        obs = task.reset(7)
        policy.reset(task, 7)
        q = policy.act(obs).queries[0]
        assert q["http_attempts"] is None and q["retry_wait_s"] == 0.0  # not an HTTP client
        cache = ResponseCache(tmp_path / "c.sqlite")
        cached = CachedClient(ScriptedClient(['{"analysis": "x", "action": "forward"}']), cache)
        policy = VLMPolicy(cached, "recovlm_relative", "target-reach")
        policy.reset(task, 7)
        policy.act(obs)
        q = policy.act(obs).queries[0]  # the same request again: from the cache
        assert q["cached"] and q["http_attempts"] == 0
    finally:
        task.close()
