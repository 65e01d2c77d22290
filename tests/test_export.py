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
    assert "45 failure question-answer pairs from 15 simulated" in card and "never" in card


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


def test_export_hf_loads_back_with_datasets(tmp_path):
    datasets = __import__("pytest").importorskip("datasets")
    sweep = tmp_path / "sweep"
    cfg = tmp_path / "c.yaml"
    cfg.write_text("name: hf\nepisodes: 2\nseed: 0\ngroups:\n  - tasks: [grasp-1d]\n"
                   "    policies: [reference]\n  - tasks: [lego-pick]\n    policies: [reference]\n"
                   "    episodes: 1\n    options: {structure_sets: [single]}\n")
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(sweep), "-q"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "hf"
    res = runner.invoke(app, ["export", str(sweep), "--format", "hf", "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = datasets.load_from_disk(str(out))
    episodes = read_episodes(sweep / "grasp-1d__reference__-__-" / "episodes.jsonl")
    motion = data["motion"]
    assert len(motion) == sum(len(e["steps"]) for e in episodes)
    first = motion[0]
    assert first["cameras"] == ["side"] and first["images"][0].size == (640, 480)
    assert first["action"] == episodes[0]["steps"][0]["action"]
    assert first["episode_metric"] == "success" and first["episode_value"] == 1.0
    trials = data["tasklevel"]
    assert len(trials) == 5 and trials[0]["reference"].size[0] > 0
    by = {r["trial"]: r for r in trials}
    assert by["lego-pick/single/fail_to_pick/seed0"]["reference_plan"] == ["Pick"]
    assert by["lego-pick/single/none/seed0"]["is_failure"] is False
    assert "datasets.load_from_disk" in (out / "README.md").read_text()
