"""`recovlm optimize` end to end against the fixture answerer (a FIXTURE, not a result), and
its front door: clear errors, the cost preview, a real model spec up to the HTTP request."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.prompting.strategy import get_strategy

pytestmark = pytest.mark.slow

#: a small space: two knobs that matter to the fixture, one that does not
SPACE = """start: relative+visual_elements+decompose_axes
knobs:
  marker_scale: {choices: [1.0, 3.0]}
  position_wording: {choices: [relative, absolute]}
  grid: {choices: [0, 4]}
text:
  evolve: [instructions]
"""
ARGS = ["--vlm", "literal-limited:", "--train-seeds", "101", "--val-seeds", "102",
        "--test-seeds", "1000", "--trials", "2", "--top-k", "1", "--variation", "clean"]


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("opt")
    (root / "space.yaml").write_text(SPACE)
    out = root / "out"
    import importlib.util

    tracked = ["--log", "tensorboard"] if importlib.util.find_spec("tensorboard") else []
    res = invoke("optimize", "target-reach", *ARGS, "--gepa-episodes", "2", "--space",
                 str(root / "space.yaml"), "--out", str(out), "--adaptive", "1", *tracked)
    assert res.exit_code == 0, res.output[-3000:]
    return root, out, res.output


def test_writes_strategy_history_report(run):
    _, out, output = run
    assert "cost preview" in output and "FIXTURE" in output
    strategy = get_strategy(str(out / "strategy.yaml"))
    assert strategy.name == "optimized-target-reach-fixture"
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert [h["number"] for h in history] == [0, 1] and history[0]["start"] is True
    result = json.loads((out / "result.json").read_text())
    assert result["fixture"] is True and set(result["test"]["levels"]) == {"clean"}
    row = result["test"]["levels"]["clean"]["optimized"]
    assert row["episodes"] == 1 and len(row["score"]["ci95"]) == 2
    for name in ("report.html", "curve.png", "pareto.png", "prompt.png", "study.db", "cache.sqlite"):
        assert (out / name).stat().st_size > 0, name
    assert "Held-out test seeds" in (out / "report.html").read_text()


def test_each_trials_score_goes_to_tensorboard(run):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _, out, _ = run
    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    scores = acc.Scalars("search/score")
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert [e.step for e in scores] == [0, 1]  # the two trials
    finished = [h for h in history if h.get("value") is not None]
    assert len(finished) >= 1 and len(scores) <= len(history)


def test_test_seeds_only_in_the_final_step(run):
    _, out, _ = run
    rows = [json.loads(line) for line in (out / "seeds.jsonl").read_text().splitlines()]
    by_phase = {p: {r["seed"] for r in rows if r["phase"] == p} for p in ("train", "val", "test")}
    assert by_phase == {"train": {101}, "val": {102}, "test": {1000}}
    first_test = next(i for i, r in enumerate(rows) if r["phase"] == "test")
    assert all(r["phase"] == "test" for r in rows[first_test:])  # nothing searched after


def test_run_and_prompts_use_the_strategy_file(run, tmp_path):
    _, out, _ = run
    path = str(out / "strategy.yaml")
    res = invoke("run", "target-reach", "--policy", "vlm", "--vlm", "literal-limited:",
                 "--strategy", path, "--episodes", "1", "--no-frames", "--out", str(tmp_path / "r"))
    assert res.exit_code == 0, res.output[-2000:]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["strategy"] == "optimized-target-reach-fixture"
    res = invoke("prompts", "target-reach", "--strategy", path, "--out", str(tmp_path / "p"))
    assert res.exit_code == 0, res.output
    res = invoke("run", "lego-pick", "--policy", "vlm", "--vlm", "literal:", "--strategy", path,
                 "--episodes", "1", "--out", str(tmp_path / "t"))
    assert res.exit_code != 0 and "motion-level strategy file" in res.output


def test_adaptive_in_the_same_command(run):
    # learnt on train and val before the held-out test (the ledger test above: no train or val
    # episode after the first test one), tested after it, in the run's meter and report
    _, out, output = run
    result = json.loads((out / "result.json").read_text())
    rep = result["adaptive"]
    assert rep == json.loads((out / "adaptive.json").read_text())
    assert rep["fixture"] and rep["test_seeds"] == [1000] and list(rep["strategies"])[0] == "winner"
    assert rep["fit_scenes"] == [["target-reach", 101], ["target-reach", 102]]
    assert rep["beats_single_best"] in ("yes", "no",
                                        "not shown (the CI of the difference includes 0)")
    spent = json.loads((out / "budget.json").read_text())
    assert spent["calls"] >= result["budget"]["calls"] + rep["calls_sent"]
    page = (out / "report.html").read_text()
    assert "Instance-adaptive choice" in page and "Beats the single best: " in page
    assert "oracle" in page and "adaptive: test: single best" in output


def test_space_recorded_and_reused(run, tmp_path):
    import shutil

    root, out, _ = run
    assert (out / "space.yaml").read_text() == SPACE
    out = Path(shutil.copytree(out, tmp_path / "out"))
    before = (out / "history.jsonl").read_text()
    # resumed with no --space: the recorded one (the shipped space would be a different study)
    res = invoke("optimize", "target-reach", *ARGS, "--gepa-episodes", "0", "--out", str(out),
                 "--resume")
    assert res.exit_code == 0, res.output[-2000:]
    assert "2 trials already finished; nothing to run" in res.output
    assert (out / "history.jsonl").read_text() == before
    assert (out / "space.yaml").read_text() == SPACE
    other = tmp_path / "other.yaml"
    other.write_text(SPACE.replace("[1.0, 3.0]", "[1.0, 2.0]"))
    res = invoke("optimize", "target-reach", *ARGS, "--out", str(out), "--resume", "--space",
                 str(other))
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert "knob marker_scale: choices: [1.0, 3.0] recorded, choices: [1.0, 2.0] given" in \
        " ".join(res.output.split()), res.output
    res = invoke("optimize-adaptive", str(out), "--space", str(other))
    assert res.exit_code == 2 and "is not the search space of" in res.output
    res = invoke("optimize", "target-reach", *ARGS, "--out", str(out), "--space", str(other))
    assert res.exit_code == 2 and "pass --resume" in res.output  # and the copy is kept
    assert (out / "space.yaml").read_text() == SPACE


def test_optimize_adaptive_on_a_finished_folder(run, tmp_path):
    import shutil

    root, out, _ = run
    out = Path(shutil.copytree(out, tmp_path / "out"))  # the other tests read the run as made
    (out / "space.yaml").unlink()  # a folder made before runs recorded their space
    result = json.loads((out / "result.json").read_text())  # as if run from another folder
    result["strategy_file"] = "elsewhere/strategy.yaml"
    (out / "result.json").write_text(json.dumps(result))
    res = invoke("optimize-adaptive", str(out))
    assert res.exit_code == 2 and "space.yaml is missing" in res.output and "--space" in res.output
    before = len((out / "seeds.jsonl").read_text().splitlines())
    res = invoke("optimize-adaptive", str(out), "--space", str(root / "space.yaml"),
                 "--candidates", "1")
    assert res.exit_code == 0, res.output[-3000:]
    assert "beats the single best" in res.output and "FIXTURE" in res.output
    assert (out / "space.yaml").read_text() == SPACE  # recorded now
    rep = json.loads((out / "adaptive.json").read_text())
    assert rep["test_seeds"] == [1000] and rep["test"]["per_scene"][0]["seed"] == 1000
    assert json.loads((out / "result.json").read_text())["adaptive"] == rep
    assert "Instance-adaptive choice" in (out / "report.html").read_text()
    added = [json.loads(line) for line in (out / "seeds.jsonl").read_text().splitlines()[before:]]
    phases = [r["phase"] for r in added]
    assert phases == sorted(phases, key=["train", "val", "test"].index) and phases[-1] == "test"
    assert {(r["phase"], r["seed"]) for r in added} == {("train", 101), ("val", 102),
                                                         ("test", 1000)}
    res = invoke("optimize-adaptive", str(out), "--candidates", "5")
    assert res.exit_code == 2 and "--candidates must be between 1 and the 1" in res.output


def test_resume_runs_no_finished_trial_again(run):
    root, out, _ = run
    before = (out / "history.jsonl").read_text()
    res = invoke("optimize", "target-reach", *ARGS, "--gepa-episodes", "0", "--space",
                 str(root / "space.yaml"), "--out", str(out), "--resume")
    assert res.exit_code == 0, res.output[-2000:]
    assert "2 trials already finished; nothing to run" in res.output
    assert (out / "history.jsonl").read_text() == before
    res = invoke("optimize", "target-reach", *ARGS, "--space", str(root / "space.yaml"),
                 "--out", str(out))
    assert res.exit_code != 0 and "pass --resume" in res.output


@pytest.mark.parametrize("args, message", [
    (["target-reach", "--vlm", "literal-limited:", "--train-seeds", "0-4", "--test-seeds", "4-6"],
     "train and test seeds overlap (4)"),
    (["target-rech", "--vlm", "literal-limited:"], "did you mean 'target-reach'"),
    (["target-reach", "--vlm", "literal-limited:", "--train-seeds", "5-1"], "runs backwards"),
    (["target-reach", "--vlm", "nosuch:model"], "unknown VLM backend"),
    (["target-reach", "--vlm", "literal-limited:", "--top-k", "2", "--adaptive", "3"],
     "--adaptive must be between 0 (off) and --top-k (2)"),
])
def test_bad_input_is_one_clear_line(tmp_path, args, message):
    res = invoke("optimize", *args, "--out", str(tmp_path / "o"), "--dry-run")
    assert res.exit_code == 2 and message in res.output, res.output
    assert "Traceback" not in res.output


def test_unknown_knob_in_space(tmp_path):
    (tmp_path / "s.yaml").write_text("knobs: {marker_size: {low: 1, high: 2}}\n")
    res = invoke("optimize", "target-reach", "--vlm", "literal-limited:", "--space",
                 str(tmp_path / "s.yaml"), "--dry-run")
    assert res.exit_code == 2 and "did you mean 'marker_scale'" in res.output


def test_real_spec_previews_then_reaches_the_server(openai_server, tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-fake-optimize-key")
    out = tmp_path / "o"
    res = invoke("optimize", "target-reach", "--vlm", "openai:gpt-4o", "--base-url",
                 openai_server.url + "/v1", "--train-seeds", "0", "--val-seeds", "1",
                 "--test-seeds", "2", "--trials", "1", "--gepa-episodes", "0",
                 "--budget-calls", "3", "--variation", "clean", "--out", str(out))
    assert "cost preview" in res.output and "USD" in res.output
    assert res.exit_code == 2 and "no trial finished" in res.output, res.output[-2000:]
    bodies = openai_server.bodies
    # the budget counts every request sent (an answer that did not parse too) and stops at 3
    assert len(bodies) == 3 and all(b["model"] == "gpt-4o" for b in bodies)
    assert any(p.get("type") == "image_url" for m in bodies[0]["messages"]
               for p in (m["content"] if isinstance(m["content"], list) else []))
    for f in out.iterdir():  # the key is in no file the run wrote
        assert b"sk-fake-optimize-key" not in f.read_bytes(), f


def test_real_spec_without_a_key_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    res = invoke("optimize", "target-reach", "--vlm", "openai:gpt-4o", "--train-seeds", "0",
                 "--val-seeds", "1", "--test-seeds", "2", "--trials", "1", "--out",
                 str(tmp_path / "o"))
    assert res.exit_code == 2 and "OPENAI_API_KEY" in res.output and "Traceback" not in res.output
    assert os.environ.get("OPENAI_API_KEY") is None and Path(tmp_path).exists()


def test_bench_config_takes_a_strategy_file(run, tmp_path):
    _, out, _ = run
    cfg = tmp_path / "sweep.yaml"
    cfg.write_text("name: opt\nepisodes: 1\nseed: 0\nsave_frames: false\ngroups:\n"
                   "  - name: optimized\n    tasks: [target-reach]\n    policies: [vlm]\n"
                   f"    strategies: [{out / 'strategy.yaml'}, full]\n"
                   "    models: ['literal-limited:']\n")
    res = invoke("bench", str(cfg), "--out", str(tmp_path / "b"))
    assert res.exit_code == 0, res.output[-3000:]
    summaries = [json.loads(p.read_text()) for p in (tmp_path / "b").glob("*/summary.json")]
    assert sorted(s["strategy"] for s in summaries) == sorted([str(out / "strategy.yaml"), "full"])
    episodes = [json.loads(p.read_text().splitlines()[0])
                for p in (tmp_path / "b").glob("*/episodes.jsonl")]
    assert sorted(e["strategy"] for e in episodes) == ["full", "optimized-target-reach-fixture"]


# ------------------------------------------------------------------ issue 26: points 3 and 6
@pytest.mark.parametrize("change", [["--val-seeds", "103"], ["--test-seeds", "101"],
                                    ["--vlm", "literal:"]])
def test_resume_of_another_search_is_refused(run, change):
    """Another model, or swapped seeds (the train seeds would become the held-out test), is
    another search: refused in one line, nothing run, the folder unchanged."""
    root, out, _ = run
    args = list(ARGS)
    for flag, value in zip(change[::2], change[1::2]):
        args[args.index(flag) + 1] = value
    if "--test-seeds" in change:
        args[args.index("--train-seeds") + 1] = "1000"
    before = (out / "study.db").stat().st_mtime_ns
    res = invoke("optimize", "target-reach", *args, "--space", str(root / "space.yaml"),
                 "--out", str(out), "--resume")
    assert res.exit_code != 0 and "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "another search" in lines[0], res.output
    assert (out / "study.db").stat().st_mtime_ns == before


def test_a_spent_budget_ends_the_search_not_the_run(tmp_path):
    """The literal answerer scores 1.0 from the first trial; a call budget that the search
    spends leaves a strategy file, tested, and exit 0 (it ended the run with exit 2)."""
    (tmp_path / "space.yaml").write_text(SPACE)
    out = tmp_path / "out"
    res = invoke("optimize", "target-reach", *ARGS[:ARGS.index("--trials")], "--trials", "6",
                 "--top-k", "2", "--variation", "clean", "--gepa-episodes", "0",
                 "--budget-calls", "40", "--space", str(tmp_path / "space.yaml"),
                 "--out", str(out))
    assert res.exit_code == 0, res.output[-3000:]
    assert (out / "strategy.yaml").exists() and (out / "result.json").exists()
    result = json.loads((out / "result.json").read_text())
    assert result["test"]["levels"]["clean"]["optimized"]["episodes"] == 1
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert len(history) < 6  # the budget stopped the search
    spent = json.loads((out / "budget.json").read_text())
    assert spent["calls"] >= 40


def test_the_budget_file_counts_every_call_as_it_is_sent(tmp_path):
    from recovlm.optimize.evaluate import BudgetMeter
    from recovlm.vlm.base import VLMResponse

    meter = BudgetMeter(max_calls=10, path=tmp_path / "budget.json")
    for _ in range(3):
        meter.record(VLMResponse(text="x", cost_usd=0.01))
    # what a process killed now would leave behind
    assert json.loads((tmp_path / "budget.json").read_text())["calls"] == 3


def test_two_searches_in_one_folder_one_is_refused(tmp_path):
    from recovlm.eval.outdir import lock_output

    (tmp_path / "space.yaml").write_text(SPACE)
    out = tmp_path / "out"
    with lock_output(out):  # another optimize (or run) writes here
        res = invoke("optimize", "target-reach", *ARGS, "--space", str(tmp_path / "space.yaml"),
                     "--out", str(out))
    assert res.exit_code != 0 and "in use by another recovlm run" in res.output
    assert not (out / "study.db").exists()


@pytest.mark.parametrize("name,content,match", [
    ("study.db", b"garbage\x00\xff", "cannot be read as the run's Optuna study"),
    ("strategy.yaml", b"garbage\x00\xff", "has no readable provenance"),
    ("strategy.yaml", b"recovlm_strategy: 1\nname: x\nparts: {}\n", "has no readable provenance"),
    ("result.json", b'{"chosen": 5}', "is not the result.json"),
    ("budget.json", b"{", "budget.json cannot be read"),
])
def test_a_damaged_run_folder_is_one_line_for_optimize_adaptive(run, tmp_path, name, content,
                                                                match):
    import shutil

    _, out, _ = run
    damaged = tmp_path / "damaged"
    shutil.copytree(out, damaged)
    (damaged / name).write_bytes(content)
    res = invoke("optimize-adaptive", str(damaged))
    assert res.exit_code != 0 and "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and match in lines[0], res.output


def test_a_search_in_the_papers_words(tmp_path):
    """``--wording paper``: every trial (the start, the winner) asked in the release's words,
    recorded in the folder's space copy and identity; a resume in other words is refused, and
    a task the release has no words for is refused before any call."""
    (tmp_path / "space.yaml").write_text("start: full\nknobs:\n  grid: {choices: [0, 4]}\n")
    out = tmp_path / "out"
    args = ["optimize", "target-reach", "--vlm", "literal:", "--train-seeds", "101",
            "--val-seeds", "102", "--test-seeds", "1000", "--trials", "1", "--top-k", "1",
            "--variation", "clean", "--gepa-episodes", "0", "--space",
            str(tmp_path / "space.yaml"), "--out", str(out)]
    res = invoke(*args, "--wording", "paper")
    assert res.exit_code == 0, res.output
    assert get_strategy(str(out / "strategy.yaml")).wording == "paper"
    assert "start: full+wording=paper" in (out / "space.yaml").read_text()
    assert json.loads((out / "run.json").read_text())["identity"]["wording"] == "paper"
    res = invoke(*args, "--wording", "recovlm", "--resume")
    assert res.exit_code == 2 and "wording" in res.output
    res = invoke("optimize", "lego-assembly", "--vlm", "literal:", "--wording", "paper",
                 "--out", str(tmp_path / "lego"))
    assert res.exit_code == 2 and "no words for lego-assembly" in res.output
