"""Tables from summaries, and the report: files inside DIR, renders in headless Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.bench import BenchOptions, run_bench
from recovlm.eval.config import load_plan
from recovlm.eval.records import append_episode, write_json_atomic
from recovlm.eval.report import write_report
from recovlm.eval.runner import summarize
from recovlm.eval.tables import load_cells, table_costs, table_three, write_tables

runner = CliRunner()


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sweep")
    cfg = root / "cfg.yaml"
    cfg.write_text("name: rep\nepisodes: 2\ngroups:\n  - tasks: [target-reach]\n    policies: [reference]\n")
    run_bench(load_plan(cfg), root / "out", BenchOptions())
    _fake_task_level_cell(root / "out")
    return root / "out"


def _fake_task_level_cell(root: Path) -> None:
    """A lego-pick cell in the task-level format, with model queries in its steps."""
    cell = root / "lego-pick__vlm__decomposed__openai-gpt-4o"
    eps = []
    for i, (ftype, pred, d, a, p) in enumerate([("fail_to_pick", "fail_to_pick", 1, 1, 1),
                                                ("fail_to_pick", "fail_to_pick", 1, 1, 0),
                                                ("pick_multiple", "wrong_color", 1, 0, 0)]):
        ep = {"episode": i, "task": "lego-pick", "policy": "vlm", "strategy": "decomposed",
              "model": "openai:gpt-4o", "seed": i, "failure_type": ftype,
              "predicted_failure_type": pred,
              "metrics": {"detection": d, "analysis": a, "planning": p},
              "steps": [{"step": 1, "action": "plan", "metrics": {}, "queries": [
                  {"name": "detector", "messages": [{"role": "user", "parts": ["is there a failure?"]}],
                   "answer": "yes", "input_tokens": 1000, "output_tokens": 50, "cost_usd": 0.003,
                   "parse_failure": i == 2}]}],
              "parse_failures": int(i == 2)}
        append_episode(cell / "episodes.jsonl", ep)
        eps.append(ep)
    write_json_atomic(cell / "summary.json", summarize(eps, {"task": "lego-pick", "policy": "vlm",
                                                             "strategy": "decomposed",
                                                             "model": "openai:gpt-4o"}))


def test_tables_have_ours_paper_and_counts(sweep):
    write_tables(sweep)
    t1 = (sweep / "table_I.md").read_text()
    assert "0.016" in t1 and "65.78%" in t1 and "reference" in t1 and "ceiling" in t1
    t2 = (sweep / "table_II.md").read_text()
    assert "215" in t2 and "31.42%" in t2
    cells = load_cells(sweep)
    t3 = table_three(cells)
    fail_row = next(r for r in t3.rows if r[0].startswith("(1)"))
    assert fail_row[3] == "2" and fail_row[4].startswith("2/2") and fail_row[6].startswith("1/2")
    assert fail_row[7] == "15 / 15 / 8"
    costs = table_costs(cells)
    total = costs.rows[-1]
    assert total[3] == "3" and total[4] == "3000" and total[6] == "0.0090" and total[7] == "1"
    csv_text = (sweep / "table_I.csv").read_text()
    assert csv_text.startswith("table,row,source,column,mean,ci_lo,ci_hi")


def test_report_files_stay_inside_the_folder(sweep):
    result = runner.invoke(app, ["report", str(sweep)])
    assert result.exit_code == 0, result.output
    html = (sweep / "report.html").read_text()
    md = (sweep / "report.md").read_text()
    assert "Table I" in html and "Table III" in md and "Episode browser" in html
    srcs = re.findall(r'src="([^"]+)"', html)
    assert any(s.endswith(".gif") for s in srcs) and any(s.endswith(".png") for s in srcs)
    assert any("frames/ep000/step00" in s for s in srcs)
    for s in srcs:
        assert not s.startswith(("/", "http")), s
        assert (sweep / s).is_file(), f"missing {s}"
    assert (sweep / "report_assets" / "confusion_lego-pick__vlm__decomposed__openai-gpt-4o.png").exists()
    assert "is there a failure?" in html  # the browser shows the model's queries


def test_report_of_a_single_run_folder(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["run", "target-reach", "--episodes", "1", "--out", str(out)]).exit_code == 0
    html, _ = write_report(out)
    assert "frames/ep000/step00_top.jpg" in html.read_text()


def test_report_of_an_empty_folder_is_a_clear_error(tmp_path):
    result = runner.invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2 and "no" in result.output and "summary.json" in result.output


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install -y chromium)")
def test_report_renders_in_headless_chromium(sweep, tmp_path):
    write_report(sweep)
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run",
             f"--user-data-dir={tmp_path / 'profile'}"]
    url = (sweep / "report.html").resolve().as_uri()
    dom = subprocess.run(flags + ["--dump-dom", url], capture_output=True, text=True, timeout=90)
    assert dom.returncode == 0, dom.stderr[-500:]
    assert "Table I: motion-level tasks" in dom.stdout and "<img" in dom.stdout
    shot = tmp_path / "shot.png"
    subprocess.run(flags + ["--window-size=1200,1600", f"--screenshot={shot}", url],
                   capture_output=True, timeout=90, cwd=tmp_path)
    from PIL import Image
    import numpy as np
    im = np.asarray(Image.open(shot).convert("L"))
    assert im.std() > 10  # not a blank page
