"""``recovlm export RUN --format qa``: a run's task-level trials as failure question-answer
pairs (detection, analysis, planning), answered from ground truth, with the images copied
beside them and a dataset card; read back and checked against the records."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.records import read_episodes

runner = CliRunner()


def test_export_qa_from_a_lego_pick_run(tmp_path):
    run = tmp_path / "run"
    res = runner.invoke(app, ["run", "lego-pick", "--episodes", "1", "--out", str(run)])
    assert res.exit_code == 0, res.output
    out = tmp_path / "qa"
    res = runner.invoke(app, ["export", str(run), "--format", "qa", "--out", str(out)])
    assert res.exit_code == 0, res.output
    pairs = [json.loads(line) for line in (out / "qa.jsonl").read_text().splitlines()]
    trials = read_episodes(run / "episodes.jsonl")
    assert len(pairs) == 3 * len(trials) == 45  # 5 types incl. success x 3 structure sets
    by = {(p["trial"], p["kind"]): p for p in pairs}
    for t in trials:
        truth = t["ground_truth"]["failure_type"]
        assert by[t["trial"], "detection"]["answer"] == ("yes" if truth == "none" else "no")
        assert by[t["trial"], "detection"]["failure_type"] == truth
    assert by["lego-pick/single/fail_to_pick/seed0", "analysis"]["answer"] == "Fail to pick up block"
    assert by["lego-pick/single/fail_to_pick/seed0", "planning"]["answer"] == "Pick"
    for p in pairs:  # the images travel with the folder
        assert all((out / img).is_file() for img in p["images"])
    card = (out / "README.md").read_text()
    assert "45 pairs from 15 trials" in card and "never from a model" in card


def test_export_bad_input_is_one_line(tmp_path):
    res = runner.invoke(app, ["export", str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and "not a folder" in res.output
    motion = tmp_path / "m"
    assert runner.invoke(app, ["run", "target-reach", "--episodes", "1", "--no-frames",
                               "--out", str(motion)]).exit_code == 0
    res = runner.invoke(app, ["export", str(motion), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "holds no task-level trials" in res.output
    res = runner.invoke(app, ["export", str(motion), "--format", "parquet"])
    assert res.exit_code == 2 and "--format must be one of qa" in res.output
