"""A model is its name and its endpoint (issue 25, point 3): the --base-url goes into the run
identity, the summary, the table labels and the cache key; a resume against another server is
refused in one line; the official API adds nothing (recorded runs and caches keep)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.records import read_episodes
from recovlm.eval.tables import CellData
from recovlm.vlm.urls import endpoint_label, endpoint_of
from tests.conftest_servers import chat_reply, make_openai_server

runner = CliRunner()
STOP = '{"action": "stop"}'


def _run(url: str, out, *extra: str):
    return runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--strategy",
                               "recovlm_relative", "--vlm", "openai:gpt-4o", "--base-url",
                               url, "--episodes", "1", "--no-frames", "--out", str(out), *extra],
                         env={"OPENAI_API_KEY": "sk-endpoint-test"})


def test_endpoint_of_names_the_server_and_nothing_secret(monkeypatch):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    assert endpoint_of("openai:gpt-4o") is None  # the official API
    assert endpoint_of("openai:gpt-4o", "https://api.openai.com/v1") is None
    assert endpoint_of("openai:m", "http://user:pw@localhost:8000/v1/?key=sk-1#x") == \
        "http://localhost:8000/v1"
    assert endpoint_of("literal:") is None and endpoint_of("hf:/models/x") is None
    monkeypatch.setenv("OPENAI_BASE_URL", "http://10.0.0.5:11434/v1")
    assert endpoint_of("openai:qwen") == "http://10.0.0.5:11434/v1"
    assert endpoint_label("http://localhost:8000/v1") == "localhost:8000/v1"


def test_a_resume_against_another_server_is_refused(tmp_path):
    first, second = make_openai_server(), make_openai_server()
    try:
        for s in (first, second):
            s.default = chat_reply(STOP)
        out = tmp_path / "run"
        assert _run(first.url + "/v1", out).exit_code == 0
        stored = json.loads((out / "run.json").read_text())
        assert stored["identity"]["endpoint"] == first.url + "/v1"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["endpoint"] == first.url + "/v1"
        assert "sk-endpoint-test" not in (out / "run.json").read_text()

        refused = _run(second.url + "/v1", out, "--episodes", "2", "--resume")
        assert refused.exit_code != 0 and "Traceback" not in refused.output
        (line,) = [ln for ln in refused.output.splitlines() if ln.startswith("error:")]
        assert "endpoint" in line and str(second.port) in line
        assert len(second.requests) == 0 and len(read_episodes(out / "episodes.jsonl")) == 1

        again = _run(first.url + "/v1", out, "--episodes", "2", "--resume")
        assert again.exit_code == 0, again.output
        assert len(read_episodes(out / "episodes.jsonl")) == 2
    finally:
        first.close()
        second.close()


def test_a_local_servers_rows_are_labelled_with_it(tmp_path):
    cell = CellData("c", tmp_path, {"task": "target-reach", "policy": "vlm",
                                    "model": "openai:gpt-4o",
                                    "endpoint": "http://localhost:8000/v1", "metrics": {}})
    assert cell.model == "openai:gpt-4o @ localhost:8000/v1"
    assert "@" in cell.label
    official = CellData("c", tmp_path, {"model": "openai:gpt-4o", "metrics": {}})
    assert official.model == "openai:gpt-4o"


def test_the_cache_key_holds_the_server(monkeypatch):
    from recovlm.vlm.base import Message
    from recovlm.vlm.openai_backend import OpenAIClient

    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    msgs = [Message.user("hi")]

    def key(base_url):
        client = OpenAIClient("gpt-4o", base_url=base_url, api_key="k")
        return client.key_material(client.prepare(msgs), None, {})

    local, other, official = key("http://127.0.0.1:1/v1"), key("http://127.0.0.1:2/v1"), key(None)
    assert local != other and local != official
    assert "endpoint" not in json.dumps(official)  # recorded official caches keep their keys


def test_a_self_judged_a_is_marked_in_the_tables(tmp_path):
    from recovlm.eval.tables import cell_mode

    own = CellData("c", tmp_path, {"model": "openai:gpt-4o", "mode": {"judge": "openai:gpt-4o"},
                                   "metrics": {}})
    other = CellData("c", tmp_path, {"model": "openai:gpt-4o",
                                     "mode": {"judge": "openai:gpt-4o-mini"}, "metrics": {}})
    assert "self-judged" in cell_mode(own) and "self-judged" not in cell_mode(other)
