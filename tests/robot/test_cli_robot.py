"""The command line: ``recovlm robot-server --sim`` in its own process, ``recovlm run --robot``
and ``recovlm grade`` through typer, with the errors a user meets."""

from __future__ import annotations

import json

import yaml
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.spec import dump_spec, spec_of
from recovlm.tasks.registry import get_task_class
from tests.robot.test_robot_server import _episodes, _serve_in_subprocess

runner = CliRunner()


def test_run_with_robot_equals_run_in_process(tmp_path):
    local = runner.invoke(app, ["run", "target-reach-wide", "--episodes", "2", "--seed", "4",
                                "--out", str(tmp_path / "local"), "--no-frames"])
    assert local.exit_code == 0, local.output
    proc, url = _serve_in_subprocess()
    try:
        remote = runner.invoke(app, ["run", "target-reach-wide", "--robot", url, "--episodes", "2",
                                     "--seed", "4", "--out", str(tmp_path / "remote"),
                                     "--no-frames"])
        assert remote.exit_code == 0, remote.output
        spec = yaml.safe_load(dump_spec(spec_of(get_task_class("target-reach-wide"))))
        spec.update(id="my-reach", perception="target-reach-wide")
        (tmp_path / "my-reach.yaml").write_text(yaml.safe_dump(spec))
        mine = runner.invoke(app, ["run", str(tmp_path / "my-reach.yaml"), "--robot", url,
                                   "--episodes", "1", "--out", str(tmp_path / "mine")])
        assert mine.exit_code == 0, mine.output
        assert (tmp_path / "mine" / "frames" / "ep000" / "step00_top.jpg").is_file()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert _episodes(tmp_path / "remote" / "episodes.jsonl") == _episodes(
        tmp_path / "local" / "episodes.jsonl")
    assert json.loads((tmp_path / "mine" / "summary.json").read_text())["task"] == "my-reach"
    # the two kinds of run do not mix in one folder
    mixed = runner.invoke(app, ["run", "target-reach-wide", "--episodes", "3", "--seed", "4",
                                "--out", str(tmp_path / "remote"), "--resume", "--no-frames"])
    assert mixed.exit_code == 2 and "robot" in mixed.output


def test_user_errors_are_one_line(tmp_path):
    spec = tmp_path / "mine.yaml"
    spec.write_text("id: x\n")
    r = runner.invoke(app, ["run", str(spec), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "runs on a robot; pass --robot URL" in r.output
    r = runner.invoke(app, ["run", str(spec), "--robot", "http://127.0.0.1:9"])
    assert r.exit_code == 2 and "mine.yaml: cameras: Field required" in r.output
    r = runner.invoke(app, ["run", "target-reach", "--robot", "http://127.0.0.1:9",
                            "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "unreachable" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["run", "target-reach", "--robot", "robot:80"])
    assert r.exit_code == 2 and "--robot" in r.output
    r = runner.invoke(app, ["robot-server"])
    assert r.exit_code == 2 and "pass --sim TASK" in r.output
    r = runner.invoke(app, ["robot-server", "--sim", "target-reach", "--workspace", "1,2,3"])
    assert r.exit_code == 2 and "six numbers" in r.output
    r = runner.invoke(app, ["robot-server", "--sim", "no-such-task"])
    assert r.exit_code == 2 and "unknown task" in r.output
    r = runner.invoke(app, ["robot-server", "--kinova", str(tmp_path / "none.yaml")])
    assert r.exit_code == 2 and "cannot read Kinova config" in r.output


def test_grade_asks_once_per_episode_and_rewrites_the_summary(tmp_path):
    out = tmp_path / "run"
    r = runner.invoke(app, ["run", "grasp-1d", "--episodes", "3", "--out", str(out),
                            "--no-frames"])
    assert r.exit_code == 0, r.output
    lines = (out / "episodes.jsonl").read_text().splitlines()
    eps = [json.loads(line) for line in lines]
    for ep in eps:  # as a real arm logs them: no simulator metric
        del ep["metrics"]["success"]
    (out / "episodes.jsonl").write_text("".join(json.dumps(ep) + "\n" for ep in eps))
    r = runner.invoke(app, ["grade", str(out)], input="y\nmaybe\nn\n1\n")
    assert r.exit_code == 0, r.output
    assert "success: answer y or n, not 'maybe'" in r.output
    graded = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [ep["metrics"]["success"] for ep in graded] == [1.0, 0.0, 1.0]
    assert all(ep["metrics_source"] == "operator" for ep in graded)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metrics"]["success"]["mean"] == 2 / 3
    r = runner.invoke(app, ["grade", str(out)], input="")  # nothing left to ask
    assert r.exit_code == 0
    r = runner.invoke(app, ["grade", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "has no episodes.jsonl" in r.output
