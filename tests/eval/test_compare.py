"""``recovlm compare``: a leaderboard of two runs (the reference and the literal answerer on
the same seeds): each task's metric with its interval, costs per episode, paired differences
on the shared seeds, the paper's rows; written as Markdown, HTML and CSV."""

from __future__ import annotations

import csv
import json

from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.compare import paired_difference

runner = CliRunner()

CFG = """
name: cmp
episodes: 2
seed: 3
save_frames: false
groups:
  - tasks: [grasp-1d, target-reach]
    policies: [POLICY]
    MODEL
"""


def _sweep(tmp_path, name: str, policy: str, model: str = "") -> str:
    cfg = tmp_path / f"{name}.yaml"
    cfg.write_text(CFG.replace("POLICY", policy).replace("MODEL", model))
    out = tmp_path / name
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(out), "-q"])
    assert res.exit_code == 0, res.output
    return str(out)


def test_a_leaderboard_of_two_runs(tmp_path):
    ref = _sweep(tmp_path, "ref", "reference")
    lit = _sweep(tmp_path, "lit", "vlm", 'strategies: [full]\n    models: ["literal:"]')
    res = runner.invoke(app, ["compare", ref, lit, "--out", str(tmp_path / "board")],
                        env={"COLUMNS": "300"})
    assert res.exit_code == 0, res.output
    md = (tmp_path / "board" / "leaderboard.md").read_text()
    assert "| reference | - | - | clean | 2/2 [34%, 100%] |" in md
    assert "| literal: | full | recovlm | clean |" in md
    assert "| paper: GPT-4o, optimized | full | paper | real robot | 10/10 |" in md
    assert "Paired differences against reference / - / - / clean" in md
    html = (tmp_path / "board" / "leaderboard.html").read_text()
    assert html.count("<table>") == 2 and "literal:" in html
    # the report of both runs: the leaderboard in the first run's folder, linked from each
    res = runner.invoke(app, ["report", ref, lit])
    assert res.exit_code == 0, res.output
    from pathlib import Path

    board = Path(ref) / "leaderboard" / "leaderboard.html"
    assert "| literal: | full | recovlm | clean |" in board.with_suffix(".md").read_text()
    for run, link in ((ref, "leaderboard/leaderboard.html"),
                      (lit, "../ref/leaderboard/leaderboard.html")):
        page = (Path(run) / "report.html").read_text()
        assert f'<a href="{link}">Leaderboard</a>' in page
        assert (Path(run) / link).resolve() == board.resolve()
    rows = list(csv.DictReader(open(tmp_path / "board" / "leaderboard.csv")))
    ours = [r for r in rows if r["source"] == "ours"]
    assert {(r["row"].split(" / ")[0], r["task"]) for r in ours} == {
        ("reference", "grasp-1d"), ("reference", "target-reach"),
        ("literal:", "grasp-1d"), ("literal:", "target-reach")}
    lit_grasp = next(r for r in ours if r["row"].startswith("literal:") and r["task"] == "grasp-1d")
    steps = sum(len(json.loads(line)["steps"]) for line in
                open(f"{lit}/grasp-1d__vlm__full__literal/episodes.jsonl"))
    # full on grasp-1d: a reasoning and a summary turn per step; 2 episodes
    assert float(lit_grasp["calls_per_episode"]) == 2 * steps / 2
    paired = [r for r in rows if r["source"] == "paired"]
    assert {r["task"] for r in paired} == {"grasp-1d", "target-reach"}
    assert all(r["n"] == "2" for r in paired)  # the same two seeds in both runs


def test_paired_differences_use_the_shared_seeds_only():
    d = paired_difference({1: 0.5, 2: 0.7, 3: 0.1}, {2: 0.9, 3: 0.3, 4: 1.0})
    assert d["n"] == 2 and abs(d["mean"] - 0.2) < 1e-12
    assert paired_difference({1: 0.5}, {2: 0.5}) is None


def test_compare_bad_input_is_one_line(tmp_path):
    res = runner.invoke(app, ["compare", str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and "not a folder" in res.output
    (tmp_path / "empty").mkdir()
    res = runner.invoke(app, ["compare", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no run cells" in res.output


def test_rows_tell_pivot_and_watched_cells_from_the_paper_controller():
    from pathlib import Path

    from recovlm.eval.compare import group_rows
    from recovlm.eval.tables import CellData

    def cell(policy, strategy, monitor=None):
        summary = {"task": "target-reach", "policy": policy, "strategy": strategy,
                   "model": "literal:", **({"monitor": monitor} if monitor else {})}
        return CellData(policy, Path("."), summary)

    rows = group_rows([cell("vlm", "full"), cell("scripted", "full", "vlm"), cell("pivot", None)])
    assert [r.label for r in rows] == ["literal:", "scripted literal: watched by vlm",
                                       "pivot literal:"]
