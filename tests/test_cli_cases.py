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


def test_cases_command_runs_a_folder(tmp_path, openai_server):
    cases = tmp_path / "cases"
    _case(cases, "pick_fail1_case1")
    broken = _case(cases, "pick_fail2_case1")
    (broken / "obs.jpg").unlink()  # a missing image: this case errors, the other runs
    summary = {"detected": True, "failure_type": "fail_to_pick", "reason": "nothing in the gripper",
               "plan": ["Pick"]}
    openai_server.push("I see the correct result.", "The gripper is empty.",
                       "The block was not picked up.", json.dumps(summary))
    out = tmp_path / "out"
    result = runner.invoke(app, ["cases", str(cases), "--vlm", "openai:test-model",
                                 "--base-url", openai_server.url + "/v1", "--out", str(out)],
                           env={"OPENAI_API_KEY": "sk-test-SECRET123"})
    assert result.exit_code == 0, result.output
    answers = json.loads((out / "pick_fail1_case1" / "answers.json").read_text())
    assert len(answers["turns"]) == 3
    assert "pick_fail2_case1" in result.output  # its error is reported
    assert len(openai_server.requests) == 4  # three turns + the grading summary, none for the broken case
    for path in out.rglob("*"):
        if path.is_file():
            assert b"sk-test-SECRET123" not in path.read_bytes()


def test_cases_command_requires_a_key_for_openai(tmp_path):
    _case(tmp_path, "pick_fail1_case1")
    result = runner.invoke(app, ["cases", str(tmp_path), "--vlm", "openai:gpt-4o", "--out", str(tmp_path / "o")],
                           env={"OPENAI_API_KEY": "", "OPENAI_BASE_URL": ""})
    assert result.exit_code == 2 and "OPENAI_API_KEY" in result.output
