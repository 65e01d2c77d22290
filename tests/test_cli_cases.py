"""`recovlm cases` end to end: a folder in the paper's release format, a local
OpenAI-compatible server, answers saved and graded."""

import json

from PIL import Image
from typer.testing import CliRunner

from recovlm.cli import app

runner = CliRunner()


def _case(root, name, images=("ref.jpg", "obs.jpg")):
    folder = root / name
    folder.mkdir(parents=True)
    for i, img in enumerate(images):
        Image.new("RGB", (80, 60), (200, 20 * i, 20)).save(folder / img)
    query = {"system_msg": "You check a robot's Lego pick.",
             "query": [["This is the correct result.", ["ref.jpg"]],
                       ["This is what happened.", ["obs.jpg"]],
                       ["What is the error?", None]]}
    (folder / "query.json").write_text(json.dumps(query))
    return folder


def _answer(req):
    """Free text for the conversation; for each schema the object it asks for."""
    fmt = ((req.json.get("response_format") or {}).get("json_schema") or {}).get("name")
    if fmt == "OpenSummary":
        return json.dumps({"detected": True, "reason": "nothing in the gripper",
                           "plan": ["Pick"]})
    if fmt == "ClosedSetAnswer":
        return json.dumps({"failure_type": "fail_to_pick"})
    if fmt == "JudgeVerdict":
        return json.dumps({"correct": True, "explanation": "it says nothing was picked"})
    return "The block was not picked up."


def test_cases_command_runs_a_folder(tmp_path, openai_server):
    """The release's protocol by default: 5 samples per case, no temperature sent (the provider's default), max_tokens 512,
    each graded by the same model as judge."""
    cases = tmp_path / "cases"
    _case(cases, "pick_fail1_case1")
    broken = _case(cases, "pick_fail2_case1")
    (broken / "obs.jpg").unlink()  # a missing image: this case errors, the other runs
    openai_server.default = _answer
    out = tmp_path / "out"
    result = runner.invoke(app, ["cases", "--closed-set", str(cases), "--vlm", "openai:test-model",
                                 "--base-url", openai_server.url + "/v1", "--out", str(out)],
                           env={"OPENAI_API_KEY": "sk-test-SECRET123"})
    assert result.exit_code == 0, result.output
    answers = json.loads((out / "pick_fail1_case1" / "answers.json").read_text())
    assert len(answers["turns"]) == 3 and answers["grade"]["analysis"]
    assert answers["grade"]["judge"]["judge"] == "openai:test-model"
    assert all((out / "pick_fail1_case1" / f"answers_r{k}.json").is_file() for k in range(1, 5))
    assert "pick_fail2_case1" in result.output  # its error is reported
    # 5 x (three turns, the summary, the closed-set branch, the judge); none for the broken case
    assert len(openai_server.requests) == 5 * 6
    convo = [b for b in openai_server.bodies if "temperature" not in b]
    assert len(convo) == 5 * 5 and all(b["max_tokens"] == 512 for b in convo)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["repeats"] == 5 and summary["metrics"]["analysis"]["n"] == 5
    assert summary["per_repeat"]["detection"]["rates"] == [1.0] * 5
    for path in out.rglob("*"):
        if path.is_file():
            assert b"sk-test-SECRET123" not in path.read_bytes()


def test_cases_command_repeats_rule_judge_and_bad_input(tmp_path, openai_server):
    cases = tmp_path / "cases"
    _case(cases, "pick_fail1_case1")
    openai_server.default = _answer
    base = ["cases", "--closed-set", str(cases), "--vlm", "openai:test-model", "--base-url",
            openai_server.url + "/v1", "--out", str(tmp_path / "o")]
    result = runner.invoke(app, base + ["--repeats", "1", "--judge", "rule",
                                        "--sampling", "greedy", "--wording", "paper"])
    assert result.exit_code == 0, result.output
    assert len(openai_server.requests) == 3 + 2  # no judge call: the rule judge is offline
    assert all(b["temperature"] == 0.0 and "max_tokens" not in b for b in openai_server.bodies)
    answers = json.loads((tmp_path / "o" / "pick_fail1_case1" / "answers.json").read_text())
    assert answers["grade"]["judge"]["judge"] == "rule" and answers["grade"]["analysis"]
    for bad, msg in ((["--repeats", "0"], "--repeats"), (["--sampling", "hot"], "--sampling"),
                     (["--judge", "nope:"], "--judge"),
                     (["--wording", "recovlm"], "its query.json")):
        result = runner.invoke(app, base + bad)
        assert result.exit_code == 2 and msg in result.output, result.output


def test_cases_command_requires_a_key_for_openai(tmp_path):
    _case(tmp_path, "pick_fail1_case1")
    result = runner.invoke(app, ["cases", "--closed-set", str(tmp_path), "--vlm", "openai:gpt-4o", "--out", str(tmp_path / "o")],
                           env={"OPENAI_API_KEY": "", "OPENAI_BASE_URL": ""})
    assert result.exit_code == 2 and "OPENAI_API_KEY" in result.output


def test_cases_command_takes_the_model_transport_flags(tmp_path, openai_server):
    """--timeout and --retry-budget reach the client through the same ModelOptions as `run`:
    a reply that comes too late is timed out and retried until the budget ends (an outage,
    exit 1, finished cases kept) instead of waiting 10 s; a misspelt or bad flag is one
    line."""
    import time

    from tests.conftest_servers import Reply, chat_reply

    _case(tmp_path / "cases", "pick_fail1_case1")
    openai_server.default = lambda req: Reply(body=chat_reply("late").body, delay_s=10.0)
    args = ["cases", "--closed-set", str(tmp_path / "cases"), "--vlm", "openai:test-model",
            "--base-url", openai_server.url + "/v1", "--out", str(tmp_path / "out"),
            "--repeats", "1", "--no-grade"]
    env = {"OPENAI_API_KEY": "sk-test"}
    t0 = time.monotonic()
    result = runner.invoke(app, [*args, "--timeout", "0.3", "--retry-budget", "1"], env=env)
    elapsed = time.monotonic() - t0
    assert result.exit_code == 1, result.output
    assert "finished cases are kept" in result.output and elapsed < 8, (elapsed, result.output)
    # the --timeout: recovlm's deadline ("no complete reply within 0.3 s") or, on a loaded
    # machine, the SDK's own read timeout, set to the same 0.3 s, fires first
    assert "timed out" in result.output.lower(), result.output
    assert "1 s retry budget" in result.output  # the --retry-budget
    result = runner.invoke(app, [*args, "--timout", "3"], env=env)
    assert result.exit_code == 2 and "No such option: --timout" in result.output
    assert "--timeout" in result.output  # click's "did you mean"
    result = runner.invoke(app, [*args, "--retry-budget", "0"], env=env)
    assert result.exit_code == 2 and "--retry-budget must be a positive" in result.output
    assert "--image-max-side" in runner.invoke(app, ["cases", "--help"]).output
