"""Fault injection: a local OpenAI-compatible server that misbehaves (500, 401, timeout,
mid-body close, an HTML page with status 200, ``choices: []``, an answer outside the enum, a
slow trickle), run against ``recovlm run``, ``recovlm bench`` and ``recovlm cases``.

For every fault and command: the exit code, what is recorded (an outage never becomes an
episode, a cell marked complete, or a scored case; an answer that fails validation is a parse
failure, which is a result), that the error is one line naming the server's URL and never a
traceback, and what ``--resume`` redoes once the server is healthy again (exactly what was
not recorded). docs/reliability.md lists these tests beside the faults.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.records import read_episodes
from tests.conftest_servers import FAULTS, OUTAGE_FAULTS, chat_reply, fault_reply

runner = CliRunner()
STOP = '{"action": "stop"}'  # a valid answer that ends a target-reach episode at once


@pytest.fixture
def env():
    # fail fast: two attempts, 10 ms backoff, a 2 s budget (what --timeout does not bound)
    return {"OPENAI_API_KEY": "sk-test-FAULTS", "OPENAI_BASE_URL": "",
            "RECOVLM_RETRY_ATTEMPTS": "2", "RECOVLM_RETRY_BASE_S": "0.01",
            "RECOVLM_RETRY_BUDGET_S": "2", "COLUMNS": "200"}


def _error_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("error:")]


def _assert_clean_failure(result, server, fault: str) -> None:
    assert result.exit_code != 0, result.output
    assert "Traceback" not in result.output
    errors = _error_lines(result.output)
    assert len(errors) == 1, result.output
    if fault != "401":  # every outage names the server it could not get an answer from
        assert f"127.0.0.1:{server.port}" in errors[0], errors[0]


def _episodes(log: Path) -> list[int]:
    return sorted(e["episode"] for e in read_episodes(log))


# --------------------------------------------------------------------------------------- run
def _run(server, out: Path, env: dict, *extra: str):
    return runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--strategy", "recovlm_relative",
                               "--vlm", "openai:fake", "--base-url", server.url + "/v1",
                               "--episodes", "2", "--no-frames", "--timeout", "1",
                               "--out", str(out), *extra], env=env)


@pytest.mark.parametrize("fault", FAULTS)
def test_run_under_fault(fault, tmp_path, openai_server, env):
    out = tmp_path / "run"
    openai_server.push(STOP)  # episode 0 gets its answer; then the server misbehaves
    openai_server.default = fault_reply(fault)
    first = _run(openai_server, out, env)
    log = out / "episodes.jsonl"
    if fault in OUTAGE_FAULTS:
        _assert_clean_failure(first, openai_server, fault)
        assert _episodes(log) == [0]  # the episode in flight is not recorded
        assert not (out / "summary.json").exists()
    else:  # a completion whose content fails validation: a parse failure, recorded
        assert first.exit_code == 0, first.output
        assert _episodes(log) == [0, 1]
        summary = json.loads((out / "summary.json").read_text())
        assert summary["episodes"] == 2 and summary["parse_failures"] == 1
        assert summary["policy_errors"] == 0
    openai_server.default = chat_reply(STOP)
    before = len(openai_server.requests)
    again = _run(openai_server, out, env, "--resume")
    assert again.exit_code == 0, again.output
    redone = len(openai_server.requests) - before
    assert redone == (1 if fault in OUTAGE_FAULTS else 0)  # exactly the unrecorded episode
    assert _episodes(log) == [0, 1]
    eps = read_episodes(log)
    assert all(e["policy_error"] is None for e in eps)
    for path in out.rglob("*"):
        if path.is_file():
            assert b"sk-test-FAULTS" not in path.read_bytes()


# ------------------------------------------------------------------------------------- bench
CELL = "target-reach__vlm__recovlm_relative__openai-fake"


def _bench(server, cfg: Path, out: Path, env: dict, *extra: str):
    return runner.invoke(app, ["bench", str(cfg), "--out", str(out), "--base-url",
                               server.url + "/v1", "--timeout", "1", *extra], env=env)


# inline: one thread in the parent; pool: a worker process with 8 episode threads (two
# episodes in flight at once, so which one gets the good answer is up to the scheduler)
BENCH_CASES = ([(f, "inline") for f in FAULTS]
               + [(f, "pool") for f in ("500", "html-200", "empty-choices", "wrong-enum")])


@pytest.mark.parametrize("fault, executor", BENCH_CASES)
def test_bench_under_fault(fault, executor, tmp_path, openai_server, env):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("episodes: 2\nsave_frames: false\ngroups:\n  - tasks: [target-reach]\n"
                   "    policies: [vlm]\n    strategies: [recovlm_relative]\n    models: ['openai:fake']\n")
    out = tmp_path / "bench"
    openai_server.push(STOP)
    openai_server.default = fault_reply(fault)
    conc = ["--max-concurrency", "1" if executor == "inline" else "8"]
    first = _bench(openai_server, cfg, out, env, *conc)
    log = out / CELL / "episodes.jsonl"
    status = json.loads((out / "status.json").read_text())
    if fault in OUTAGE_FAULTS:
        assert first.exit_code == 1, first.output
        assert "Traceback" not in first.output
        landed = _episodes(log)
        assert len(landed) == 1  # the episode that got an answer; not the one that met the fault
        if executor == "inline":
            assert landed == [0]
        assert CELL not in status["complete"]
        assert any(f"127.0.0.1:{openai_server.port}" in m or fault == "401"
                   for m in status["errors"].values())
    else:
        assert first.exit_code == 0, first.output
        assert _episodes(log) == [0, 1] and status["complete"] == [CELL]
    openai_server.default = chat_reply(STOP)
    before = len(openai_server.requests)
    again = _bench(openai_server, cfg, out, env, "--resume", *conc)
    assert again.exit_code == 0, again.output
    assert len(openai_server.requests) - before == (1 if fault in OUTAGE_FAULTS else 0)
    assert _episodes(log) == [0, 1]
    assert json.loads((out / "status.json").read_text())["complete"] == [CELL]


# ------------------------------------------------------------------------------------- cases
SUMMARY = json.dumps({"detected": True, "failure_type": "fail_to_pick",
                      "reason": "the gripper is empty", "plan": ["Pick"]})


def _case(root: Path, name: str) -> None:
    folder = root / name
    folder.mkdir(parents=True)
    for i, img in enumerate(("ref.jpg", "obs.jpg")):
        Image.new("RGB", (80, 60), (200, 20 * i, 20)).save(folder / img)
    (folder / "query.json").write_text(json.dumps({
        "system_msg": "You check a robot's Lego pick.",
        "query": [["This is the correct result.", ["ref.jpg"]],
                  ["This is what happened.", ["obs.jpg"]], ["What is the error?", None]]}))


def _cases(server, root: Path, out: Path, env: dict, *extra: str):
    return runner.invoke(app, ["cases", "--closed-set", str(root), "--vlm", "openai:fake", "--base-url",
                               server.url + "/v1", "--out", str(out), "--repeats", "1",
                               "--judge", "rule", *extra], env=env)


@pytest.mark.parametrize("fault", FAULTS)
def test_cases_under_fault(fault, tmp_path, openai_server, env):
    root = tmp_path / "in"
    _case(root, "pick_fail1_case1")
    _case(root, "pick_fail1_case2")
    out = tmp_path / "cases"
    # the first case gets its answers: three turns, the summary, the closed-set branch
    openai_server.push("ok", "ok", "ok", SUMMARY, SUMMARY)
    openai_server.default = fault_reply(fault)
    first = _cases(openai_server, root, out, env)
    second = json.loads((out / "pick_fail1_case2" / "answers.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    if fault in OUTAGE_FAULTS:
        _assert_clean_failure(first, openai_server, fault)
        assert second["error"] and second["grade"] is None  # recorded as failed, not scored
        assert summary["metrics"]["detection"]["n"] == 1  # only the first case is scored
    else:  # free-text turns take any text; the structured summary fails validation: a miss
        assert first.exit_code == 0, first.output
        assert second["error"] is None and second["grading_error"]
        assert summary["metrics"]["detection"]["n"] == 2
    openai_server.default = lambda req: (chat_reply(SUMMARY) if "response_format" in req.json
                                         else chat_reply("ok"))
    before = len(openai_server.requests)
    again = _cases(openai_server, root, out, env, "--resume")
    assert again.exit_code == 0, again.output
    assert len(openai_server.requests) - before == (5 if fault in OUTAGE_FAULTS else 0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metrics"]["detection"]["n"] == 2 and summary["errors"] == 0
