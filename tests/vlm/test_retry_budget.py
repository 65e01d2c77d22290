"""``--retry-budget SECONDS`` (the seconds one request may spend retrying transient errors,
:attr:`recovlm.vlm.retry.RetryPolicy.max_total_s`) goes from the command line through
:class:`recovlm.vlm.options.ModelOptions` to the backends and changes what a run does: a
server that answers 500 three times (each asking for 0.2 s: 0.6 s of waiting) stops a run
whose budget is smaller, and not one whose budget is larger."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.config import BenchConfig, Cell
from recovlm.eval.options import BenchOptions
from recovlm.eval.records import read_episodes
from recovlm.tasklevel.kind import cell_model_options as suite_model_options
from recovlm.eval.wiring import policy_options
from recovlm.policies.factory import make_policy
from recovlm.vlm.options import ModelOptions
from tests.conftest_servers import chat_reply, openai_error

runner = CliRunner()
FAILURES = 3  # 500s before the server answers
WAIT = "0.2"  # seconds each 500 asks the client to wait


def _run(server, out: Path, budget: str):
    server.push(*[openai_error(500, "overloaded", retry_after=WAIT)] * FAILURES)
    server.default = chat_reply('{"action": "stop"}')
    return runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--strategy",
                               "relative", "--vlm", "openai:fake", "--base-url",
                               server.url + "/v1", "--episodes", "1", "--no-frames",
                               "--retry-budget", budget, "--out", str(out)],
                         env={"OPENAI_API_KEY": "sk-x"})


def test_a_budget_below_the_outage_stops_the_run_in_one_line(openai_server, tmp_path):
    res = _run(openai_server, tmp_path / "run", "0.3")
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    said = " ".join(res.output.split())
    # the last error is the 500, or (on a loaded machine) the attempt the budget's remainder
    # timed out; either way the budget is what stopped it
    assert "0.3 s retry budget" in said, said
    assert len(openai_server.requests) < FAILURES + 1  # gave up before the answer
    assert read_episodes(tmp_path / "run" / "episodes.jsonl") == []


def test_a_budget_above_the_outage_rides_it_out(openai_server, tmp_path):
    res = _run(openai_server, tmp_path / "run", "30")
    assert res.exit_code == 0, res.output
    assert len(openai_server.requests) > FAILURES  # the 500s, then the episode's answers
    (episode,) = read_episodes(tmp_path / "run" / "episodes.jsonl")
    assert episode["episode"] == 0


def test_a_bad_budget_is_one_line_naming_the_flag(tmp_path):
    for command in ("run", "bench"):
        target = "target-reach" if command == "run" else "smoke"
        res = runner.invoke(app, [command, target, "--retry-budget", "0",
                                  "--out", str(tmp_path / command)])
        assert res.exit_code == 2
        assert "--retry-budget must be a positive number of seconds" in res.output


def test_the_budget_reaches_every_client_that_retries():
    vlm = make_policy("vlm", vlm="openai:m", base_url="http://127.0.0.1:9/v1",
                      task="target-reach", retry_budget=4.5)
    assert vlm.client.retry.max_total_s == 4.5
    openvla = make_policy("openvla", task="target-reach", retry_budget=2.0)
    assert openvla.client.retry.max_total_s == 2.0
    default = make_policy("vlm", vlm="openai:m", base_url="http://127.0.0.1:9/v1")
    assert default.client.retry.max_total_s == pytest.approx(300.0)
    # a sweep's model cells, motion and task-level, get the command line's budget
    opts = BenchOptions(model=ModelOptions(retry_budget=7.0))
    cell = Cell("target-reach", "vlm", "full", "literal:", 0, 1, "g")
    assert policy_options(cell, opts, {})["retry_budget"] == 7.0
    suite = Cell("lego-pick", "vlm", None, "openai:m", 0, 1, "g")
    assert suite_model_options(suite, opts, BenchConfig(groups=[{"tasks": ["lego-pick"]}])
                               ).retry_budget == 7.0
