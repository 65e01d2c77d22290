"""recovlm bench with task-level cells: a model sweep end to end against the fake server (then
replayed from the cache with a dead server), the report's confusion matrices, and SIGKILL
then --resume on a lego-pick cell."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.records import read_episodes

runner = CliRunner()
DEAD_URL = "http://127.0.0.1:9/v1"  # the discard port: nothing listens

VLM_CFG = """
name: e2e
episodes: 1
seed: 0
save_frames: false
groups:
  - tasks: [target-reach]
    policies: [vlm]
    strategies: [relative]
    models: ["openai:test-model"]
  - tasks: [lego-pick]
    policies: [vlm]
    strategies: [original]
    models: ["openai:test-model"]
    options: {structure_sets: [single]}
"""
TR_CELL = "target-reach__vlm__relative__openai-test-model"
LP_CELL = "lego-pick__vlm__original__openai-test-model"


def instance(schema: dict, defs: dict | None = None) -> object:
    """A minimal valid instance of a JSON schema (first enum value, every property)."""
    defs = {**(defs or {}), **schema.get("$defs", {})}
    if "$ref" in schema:
        return instance(defs[schema["$ref"].split("/")[-1]], defs)
    for key in ("anyOf", "oneOf", "allOf"):
        if key in schema:
            opts = [s for s in schema[key] if s.get("type") != "null"] or schema[key]
            return instance(opts[0], defs)
    if "const" in schema:
        return schema["const"]
    if "enum" in schema:
        return schema["enum"][0]
    t = schema.get("type", "object")
    if t == "object":
        return {k: instance(v, defs) for k, v in schema.get("properties", {}).items()}
    if t == "array":
        return [instance(schema.get("items", {}), defs) for _ in range(schema.get("minItems", 0))]
    lo = schema.get("minimum", schema.get("exclusiveMinimum", 0))
    return {"string": "seen", "boolean": True, "integer": int(lo), "number": float(lo)}.get(t, None)


def schema_answer(req) -> str:
    """Free text without a schema; with one, a valid object for whatever schema was asked."""
    rf = req.json.get("response_format")
    if not rf:
        return "The gripper holds something; the cube is left of the target."
    if rf.get("type") == "json_schema":
        return json.dumps(instance(rf["json_schema"]["schema"]))
    return "{}"


def _comparable(ep: dict) -> tuple:
    """What must not change between a live run and its replay (not timings or cache flags)."""
    if "trial" in ep:
        return (ep["trial"], ep["seed"], json.dumps(ep["metrics"], sort_keys=True),
                ep["predicted_failure_type"], json.dumps(ep["summary"], sort_keys=True),
                tuple(t["answer"] for t in ep["turns"]))
    return (ep["episode"], ep["seed"], json.dumps(ep["metrics"], sort_keys=True),
            tuple(s["action"] for s in ep["steps"]),
            tuple(q.get("answer") for s in ep["steps"] for q in s.get("queries") or []))


def test_bench_with_model_cells_end_to_end_then_replay(tmp_path, openai_server, trials_root):
    openai_server.default = schema_answer
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(VLM_CFG)
    cache = tmp_path / "cache.sqlite"
    out = tmp_path / "live"
    common = ["--max-concurrency", "1", "--cache", str(cache)]
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(out), "--base-url",
                              openai_server.url + "/v1", *common], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert openai_server.requests, "the model was never called"
    for cell in (TR_CELL, LP_CELL):
        assert (out / cell / "episodes.jsonl").is_file() and (out / cell / "summary.json").is_file()
    tr = read_episodes(out / TR_CELL / "episodes.jsonl")
    assert len(tr) == 1 and tr[0]["steps"] and not any(
        (s.get("decision") or {}).get("info", {}).get("error") for s in tr[0]["steps"])
    lp = read_episodes(out / LP_CELL / "episodes.jsonl")
    assert sorted(r["failure_type"] for r in lp) == sorted(
        ["fail_to_pick", "pick_multiple", "pick_wrong_color", "pick_multiple_wrong_color", "none"])
    assert all(r["structure_set"] == "single" and r["seed"] == 0 and not r["error"] for r in lp)
    assert all(r["turns"] and r["predicted_failure_type"] for r in lp)
    # the structured summary was asked with the OpenSummary schema and answered by it
    asked = [b["response_format"]["json_schema"]["schema"] for b in openai_server.bodies
             if b.get("response_format")]
    assert any("detected" in s.get("properties", {}) for s in asked)
    summary = json.loads((out / LP_CELL / "summary.json").read_text())
    assert summary["episodes"] == 5 and summary["structure_sets"] == ["single"]
    tables = (out / "tables.md").read_text()
    assert "lego-pick" in tables and "target-reach" in tables and "test-model" in tables

    # replay: the server gone (the same URL answers nothing now), the same episodes from the
    # cache; its key holds the server, so an answer recorded against one server never replays
    # for another (issue 25)
    calls = len(openai_server.requests)
    url = openai_server.url + "/v1"
    openai_server.close()
    replay = tmp_path / "replay"
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(replay), "--base-url", url,
                              "--cache-mode", "replay", *common], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert len(openai_server.requests) == calls
    other = runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "other"),
                                "--base-url", DEAD_URL, "--cache-mode", "replay", *common],
                          env={"COLUMNS": "200"})
    assert other.exit_code != 0 and "cache miss in replay mode" in other.output
    for cell in (TR_CELL, LP_CELL):
        a = sorted(map(_comparable, read_episodes(out / cell / "episodes.jsonl")))
        b = sorted(map(_comparable, read_episodes(replay / cell / "episodes.jsonl")))
        assert a == b, f"{cell}: the replay differs"
        sa = json.loads((out / cell / "summary.json").read_text())
        sb = json.loads((replay / cell / "summary.json").read_text())
        assert sa["metrics"] == sb["metrics"]

    # the report shows a confusion matrix for the lego cell, incl. the none/other columns
    res = runner.invoke(app, ["report", str(out)])
    assert res.exit_code == 0, res.output
    png = out / "report_assets" / f"confusion_{LP_CELL}.png"
    assert png.is_file() and png.stat().st_size > 1000
    md = (out / "report.md").read_text()
    section = md[md.index("confusion matrices"):]
    header = next(line for line in section.splitlines() if line.startswith("| true / named"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    assert cols[1:5] == ["fail_to_pick", "pick_multiple", "pick_wrong_color",
                         "pick_multiple_wrong_color"] and {"none", "other"} <= set(cols)
    predicted = {r["predicted_failure_type"] for r in lp}
    right = sum(r["metrics"]["analysis_closed"] for r in lp)  # the confusion is the closed set
    assert f"{LP_CELL}: {int(right)} of 5 trials named right from the list" in md
    assert predicted <= set(cols)
    assert f"confusion_{LP_CELL}.png" in (out / "report.html").read_text()
    assert f"confusion_{TR_CELL}" not in md  # motion cells have no failure types


def test_report_reads_the_prediction_of_older_suite_records(tmp_path):
    """Records without predicted_failure_type: derived from the summary, as the suite does."""
    from recovlm.eval.records import check_record
    from recovlm.eval.report_plots import confusion_matrix

    eps = [{"failure_type": "collapse", "summary": {"detected": True, "failure_type": "collapse"}},
           {"failure_type": "collapse", "summary": {"detected": False, "failure_type": "none"}},
           {"failure_type": "none", "summary": {"detected": True, "failure_type": "none"}},
           {"failure_type": "none", "summary": None}]
    for i, ep in enumerate(eps):  # older suite records had trial ids too
        ep["trial"] = f"lego-place/single/{ep['failure_type']}/seed{i}"
        ep["metrics"] = {}
    truth, pred, m = confusion_matrix([check_record(ep) for ep in eps])
    assert truth == ["collapse", "none"]
    assert pred == ["collapse", "none", "other", "no_answer"]
    assert m.tolist() == [[1, 1, 0, 0], [0, 0, 1, 1]]


LEGO_CFG = """
name: crash
episodes: 1
seed: 0
groups:
  - tasks: [lego-pick]
    policies: [reference]
    options: {structure_sets: [single, stack]}
"""
REF_CELL = "lego-pick__reference__-__-"


def _trials(path: Path) -> dict[str, dict]:
    recs = read_episodes(path)
    ids = [r["trial"] for r in recs]
    assert len(ids) == len(set(ids)), f"a trial appears twice in {path}"
    return {r["trial"]: r for r in recs}


def test_sigkill_then_resume_on_a_lego_cell_equals_uninterrupted(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(LEGO_CFG)
    # a fresh trial cache: rendering (~0.3 s a trial) keeps the cell running long enough to kill
    env = dict(os.environ, COLUMNS="200", RECOVLM_TRIALS_DIR=str(tmp_path / "trials"))
    cmd = [sys.executable, "-m", "recovlm.cli", "bench", str(cfg)]
    killed = tmp_path / "killed"
    log = killed / REF_CELL / "episodes.jsonl"
    proc = subprocess.Popen(cmd + ["--out", str(killed)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and len(read_episodes(log)) < 2 and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    landed = len(read_episodes(log))
    assert 2 <= landed < 10, f"{landed} trials landed: the kill was not mid-run"
    assert not (killed / REF_CELL / "summary.json").exists()
    resumed = subprocess.run(cmd + ["--out", str(killed), "--resume"], env=env,
                             capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    straight = subprocess.run(cmd + ["--out", str(tmp_path / "straight")], env=env,
                              capture_output=True, text=True, timeout=120)
    assert straight.returncode == 0, straight.stderr
    a = _trials(log)
    b = _trials(tmp_path / "straight" / REF_CELL / "episodes.jsonl")
    assert sorted(a) == sorted(b) and len(a) == 10  # 5 types x 2 sets x 1 seed, each once
    for k in a:
        assert (a[k]["metrics"], a[k]["predicted_failure_type"], a[k]["summary"]) == (
            b[k]["metrics"], b[k]["predicted_failure_type"], b[k]["summary"]), k
    sa = json.loads((log.parent / "summary.json").read_text())
    sb = json.loads((tmp_path / "straight" / REF_CELL / "summary.json").read_text())
    assert sa["episodes"] == sb["episodes"] == 10
    for key in ("metrics", "per_failure_type", "confusion", "trial_seeds"):
        assert sa[key] == sb[key], key


COUNT_CFG = """
name: counts
episodes: 1
seed: 0
save_frames: false
groups:
  - tasks: [target-reach]
    policies: [reference]
  - tasks: [lego-pick]
    policies: [reference]
    options: {structure_sets: [single]}
"""


def test_counts_include_task_level_trials(tmp_path, trials_root):
    """status.json, the progress callbacks and the console count suite trials too, and a
    finished task-level cell is listed as complete."""
    from recovlm.eval.bench import BenchOptions, run_bench
    from recovlm.eval.config import load_plan

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(COUNT_CFG)
    started, landed = [], []
    res = run_bench(load_plan(cfg), tmp_path / "a", BenchOptions(),
                    on_start=lambda total, done: started.append((total, done)),
                    on_episode=lambda key, rec: landed.append(key))
    assert started == [(1 + 5, 0)]  # 1 motion episode + 5 lego-pick trials
    assert landed.count(REF_CELL) == 5 and len(landed) == 6
    assert res.ran == 1 and res.trials == 5
    status = json.loads((tmp_path / "a" / "status.json").read_text())
    assert status["episodes_run"] == 1 and status["trials_run"] == 5
    assert status["episodes_and_trials_run"] == 6
    assert status["complete"] == sorted(["target-reach__reference__-__-", REF_CELL])
    # resumed: nothing left to run, everything counted as already done
    started.clear()
    res = run_bench(load_plan(cfg), tmp_path / "a", BenchOptions(resume=True),
                    on_start=lambda total, done: started.append((total, done)))
    assert started == [(6, 6)] and res.ran_total == 0
    out = runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "b")],
                        env={"COLUMNS": "200"})
    assert out.exit_code == 0, out.output
    assert "1 episodes and 5 trials run" in out.output


SHARED_CFG = """
name: shared
episodes: 1
seed: 3
save_frames: false
groups:
  - tasks: [lego-pick]
    policies: [reference]
    options: {structure_sets: [single], failures: [pick_multiple]}
  - tasks: [lego-place]
    policies: [reference]
    options: {structure_sets: [stack], failures: [collapse]}
"""


def test_suite_cells_of_a_sweep_run_in_the_sweeps_worker_processes(tmp_path, monkeypatch):
    """With --workers 2 the sweep hands every cell's jobs, the suites' trial samples too, to
    one executor of two worker processes, which render the trials and execute the plans;
    the records equal those of a sweep that did everything in this process (--workers 1)."""
    import recovlm.eval.executors.local as local

    started = []

    class Watched(local.ProcessExecutor):
        def submit(self, jobs):
            jobs = list(jobs)
            started.append((self.workers, sorted({j.kind for j in jobs}), len(jobs)))
            super().submit(jobs)

    monkeypatch.setattr(local, "ProcessExecutor", Watched)
    cfg = tmp_path / "shared.yaml"
    cfg.write_text(SHARED_CFG)
    monkeypatch.setenv("RECOVLM_TRIALS_DIR", str(tmp_path / "trials2"))
    res = runner.invoke(app, ["bench", str(cfg), "--workers", "2", "--out", str(tmp_path / "w2")])
    assert res.exit_code == 0, res.output
    assert started == [(2, ["task-level"], 2)]  # one executor, both suite cells' samples
    monkeypatch.setenv("RECOVLM_TRIALS_DIR", str(tmp_path / "trials1"))
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "w1")])
    assert res.exit_code == 0, res.output
    assert len(started) == 1  # --workers 1: everything in this process
    for cell in ("lego-pick__reference__-__-", "lego-place__reference__-__-"):
        a, b = (read_episodes(tmp_path / w / cell / "episodes.jsonl") for w in ("w2", "w1"))
        assert [r["trial"] for r in a] == [r["trial"] for r in b] and len(a) == 1
        assert [r["metrics"] for r in a] == [r["metrics"] for r in b]
        assert a[0]["metrics"]["recovered"] == 1.0
    assert (tmp_path / "trials2" / "lego-place" / "stack" / "collapse" / "seed3" /
            "executions").is_dir()
