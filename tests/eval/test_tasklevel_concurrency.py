"""Task-level cells answer their trials concurrently (``bench --max-concurrency``), behind the
sweep's rate limits, and write the same records and summary at any concurrency (the log
holds them in the order they finished)."""

from __future__ import annotations

import json
import threading
import time

from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.records import read_episodes

from tests.eval.test_tasklevel_bench import LP_CELL, _comparable, schema_answer

runner = CliRunner()

CFG = """
name: conc
episodes: 1
seed: 0
save_frames: false
groups:
  - tasks: [lego-pick]
    policies: [vlm]
    strategies: [original]
    models: ["openai:test-model"]
    options: {structure_sets: [single], judge: rule}
"""


class _InFlight:
    """A server answer that takes ``delay`` seconds and counts the requests in flight."""

    def __init__(self, delay: float) -> None:
        self.delay, self.now, self.most = delay, 0, 0
        self.lock = threading.Lock()

    def __call__(self, req):
        with self.lock:
            self.now += 1
            self.most = max(self.most, self.now)
        try:
            time.sleep(self.delay)
            return schema_answer(req)
        finally:
            with self.lock:
                self.now -= 1


def _run(tmp_path, server, name: str, *flags: str):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(CFG)
    out = tmp_path / name
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(out), "--base-url",
                              server.url + "/v1", *flags], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return read_episodes(out / LP_CELL / "episodes.jsonl")


def test_trials_are_answered_concurrently_with_the_same_records(tmp_path, openai_server,
                                                                 trials_root):
    gauge = _InFlight(0.1)
    openai_server.default = gauge
    one = _run(tmp_path, openai_server, "one", "--max-concurrency", "1")
    assert gauge.most == 1
    gauge.most = 0
    many = _run(tmp_path, openai_server, "many", "--max-concurrency", "5")
    assert gauge.most >= 3  # five trials' conversations at once (each asks in turns)
    assert sorted(map(_comparable, many)) == sorted(map(_comparable, one))
    assert len(many) == len(one) == len({(r["trial"], r["repeat"]) for r in one})
    summaries = [json.loads((tmp_path / n / LP_CELL / "summary.json").read_text())
                 for n in ("one", "many")]
    for s in summaries:
        s.pop("generation_s_per_trial", None)
    assert summaries[0] == summaries[1]


def test_the_sweeps_rate_limit_holds_for_task_level_calls(tmp_path, openai_server, trials_root):
    """Every model call of a task-level job, the recoverer's and the judge's, waits for the
    limiter of the worker that runs it (the executors give each worker the sweep's
    ``--rpm``/``--tpm`` share, for every kind of job)."""
    from recovlm.eval.config import load_plan
    from recovlm.eval.kinds import Worker, job_kind
    from recovlm.eval.options import BenchOptions
    from recovlm.eval.ratelimit import RateLimiter
    from recovlm.vlm.options import ModelOptions

    class Counting(RateLimiter):
        def __init__(self) -> None:
            super().__init__(rpm=6000)
            self.acquired = 0

        def acquire(self, tokens: int = 0):
            self.acquired += 1
            return super().acquire(tokens)

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(CFG.replace("judge: rule", "judge: \"openai:test-model\""))
    plan = load_plan(cfg)
    opts = BenchOptions(model=ModelOptions(base_url=openai_server.url + "/v1"))
    (cell,) = plan.runnable
    kind = job_kind(cell.kind)
    cell_plan = kind.plan(cell, tmp_path / "out", opts, plan.config)
    openai_server.default = schema_answer
    limiter = Counting()
    worker = Worker(limiter)
    records = [kind.run(job, worker) for job in cell_plan.jobs]
    assert len(records) == 5 and all(not r["error"] for r in records)
    assert any(r["grading"].get("judge") for r in records)  # the model judge was asked too
    assert limiter.acquired == len(openai_server.requests) > 5
