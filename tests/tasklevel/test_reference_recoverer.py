"""The classical recoverer's D / A / P on a subset, and the CLI on the lego-pick suite."""

import json

from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.tasklevel.reference_recoverer import ReferencePolicy
from recovlm.tasklevel.suite import grade_outcome


def test_reference_recoverer_scores_the_subset(subset):
    pol = ReferencePolicy()
    misses = []
    for t in subset:
        m, info = grade_outcome(t, pol.run_trial(t))
        if not (m["detection"] and m["analysis"] and m["planning"]):
            misses.append((t.id, m, info))
    assert not misses


def test_cli_runs_lego_pick_with_the_reference_policy(subset, tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "lego-pick", "--policy", "reference", "--episodes", "1",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["task"] == "lego-pick" and s["policy"] == "reference" and s["episodes"] == 15
    rows = {r["failure_type"]: r for r in s["per_failure_type"]}
    assert set(rows) == {"fail_to_pick", "pick_multiple", "pick_wrong_color",
                         "pick_multiple_wrong_color", "none"}
    assert all(r["n"] == 3 for r in rows.values())
    assert rows["fail_to_pick"]["paper_gpt4o_optimized"]["planning"] == 8
    assert s["metrics"]["detection"]["n"] == 12 and "ci95" in s["metrics"]["planning"]
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 15
    rec = json.loads(lines[0])
    assert {"task", "policy", "strategy", "seed", "structure_set", "failure_type", "metrics",
            "images", "turns"} <= set(rec)
    assert "3/3" in res.output
    # resume skips finished trials
    res2 = CliRunner().invoke(app, ["run", "lego-pick", "--policy", "reference", "--episodes",
                                    "1", "--out", str(out), "--resume"])
    assert res2.exit_code == 0
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 15
