"""The command line as a user runs it: results written and read back, clear errors."""

import json
import subprocess
import sys

from typer.testing import CliRunner

from recovlm.cli import app

runner = CliRunner()


def test_tasks_lists_protocol():
    result = runner.invoke(app, ["tasks"])
    assert result.exit_code == 0
    assert "target-reach" in result.output and "0.04 m" in result.output


def test_run_writes_summary_and_episodes(tmp_path):
    out = tmp_path / "run"
    result = runner.invoke(app, ["run", "target-reach", "--episodes", "2", "--seed", "3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] == "target-reach" and summary["policy"] == "reference"
    assert summary["episodes"] == 2
    assert set(summary["metrics"]["coverage"]) >= {"mean", "ci95"}
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2
    ep = json.loads(lines[0])
    assert {"task", "policy", "strategy", "seed", "metrics", "steps"} <= set(ep)
    first = ep["steps"][0]
    assert (out / first["frames"]["top"]).exists()
    assert first["action"] in ("up", "down", "forward", "backward", "stop")


def test_same_seed_same_results(tmp_path):
    for name in ("a", "b"):
        assert runner.invoke(app, ["run", "target-reach", "--episodes", "2", "--seed", "9",
                                   "--no-frames", "--out", str(tmp_path / name)]).exit_code == 0
    a = [json.loads(line) for line in (tmp_path / "a" / "episodes.jsonl").read_text().splitlines()]
    b = [json.loads(line) for line in (tmp_path / "b" / "episodes.jsonl").read_text().splitlines()]
    assert [e["metrics"] for e in a] == [e["metrics"] for e in b]
    assert [[s["action"] for s in e["steps"]] for e in a] == [[s["action"] for s in e["steps"]] for e in b]


def test_resume_skips_finished_episodes(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["run", "target-reach", "--episodes", "1", "--no-frames", "--out", str(out)]).exit_code == 0
    again = runner.invoke(app, ["run", "target-reach", "--episodes", "2", "--no-frames", "--out", str(out)])
    assert again.exit_code != 0 and "--resume" in again.output
    resumed = runner.invoke(app, ["run", "target-reach", "--episodes", "2", "--no-frames", "--resume", "--out", str(out)])
    assert resumed.exit_code == 0, resumed.output
    eps = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [e["episode"] for e in eps] == [0, 1]


def test_unknown_task_is_a_clear_error(tmp_path):
    result = runner.invoke(app, ["run", "target-rech", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "unknown task 'target-rech'" in result.output and "target-reach" in result.output


def test_episodes_must_be_positive(tmp_path):
    result = runner.invoke(app, ["run", "target-reach", "--episodes", "0", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--episodes must be a positive number" in result.output


def test_unwritable_output_directory(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    result = runner.invoke(app, ["run", "target-reach", "--episodes", "1", "--out", str(blocker / "sub")])
    assert result.exit_code == 2 and "cannot write to output directory" in result.output


def test_console_script_runs(tmp_path):
    exe = [sys.executable, "-m", "recovlm.cli", "run", "target-reach", "--episodes", "1",
           "--no-frames", "--out", str(tmp_path / "r")]
    proc = subprocess.run(exe, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "coverage" in proc.stdout


def test_replay_miss_stops_the_run_and_keeps_finished_episodes(tmp_path):
    out = tmp_path / "run"
    result = runner.invoke(app, ["run", "target-reach", "--policy", "vlm", "--strategy", "relative",
                                 "--vlm", "openai:test-model", "--base-url", "http://127.0.0.1:9/v1",
                                 "--cache", str(tmp_path / "empty.sqlite"), "--cache-mode", "replay",
                                 "--episodes", "2", "--no-frames", "--out", str(out)])
    assert result.exit_code == 2
    assert "--resume" in result.output
    assert not (out / "episodes.jsonl").exists() or (out / "episodes.jsonl").read_text() == ""


def test_summary_names_the_oracle_detector(tmp_path):
    out = tmp_path / "g"
    assert runner.invoke(app, ["run", "grasp-1d", "--episodes", "1", "--no-frames", "--out", str(out)]).exit_code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["detector"] == "oracle" and summary["detector_is_oracle"] is True


def _cli(args, **env):
    import os

    return subprocess.run([sys.executable, "-m", "recovlm.cli", *args], capture_output=True, text=True,
                          timeout=300, env={**os.environ, **env})


def test_missing_assets_is_one_clear_line_not_a_traceback(tmp_path):
    proc = _cli(["run", "target-reach", "--episodes", "1", "--out", str(tmp_path / "r")],
                RECOVLM_ASSETS=str(tmp_path / "none"))
    assert proc.returncode == 2
    assert "recovlm fetch-assets" in proc.stderr and "Traceback" not in proc.stderr


def test_bad_gl_backend_is_a_clear_error_and_other_commands_still_work(tmp_path):
    proc = _cli(["run", "target-reach", "--episodes", "1", "--out", str(tmp_path / "r")], MUJOCO_GL="bogus")
    assert proc.returncode == 2
    assert "MUJOCO_GL='bogus'" in proc.stderr and "Traceback" not in proc.stderr
    assert _cli(["tasks"], MUJOCO_GL="bogus").returncode == 0


def test_strategy_with_reference_policy_is_an_error(tmp_path):
    result = runner.invoke(app, ["run", "rotation", "--strategy", "full", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "--policy vlm" in result.output
