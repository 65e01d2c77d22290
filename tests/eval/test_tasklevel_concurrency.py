"""Task-level cells answer their trials concurrently (``bench --max-concurrency``), behind the
sweep's rate limits, and write the same records in the same order at any concurrency."""

from __future__ import annotations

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
    assert [_comparable(r) for r in many] == [_comparable(r) for r in one]  # order included


def test_the_sweeps_rate_limit_holds_for_task_level_calls(tmp_path, openai_server, trials_root,
                                                         monkeypatch):
    """Every model call of a task-level cell waits for the sweep's limiter (``--rpm``)."""
    from recovlm.eval.ratelimit import RateLimiter

    acquired = []
    real = RateLimiter.acquire
    monkeypatch.setattr(RateLimiter, "acquire",
                        lambda self, tokens=0: (acquired.append(tokens), real(self, tokens))[1])
    openai_server.default = schema_answer
    records = _run(tmp_path, openai_server, "limited", "--max-concurrency", "5",
                   "--rpm", "6000")
    assert len(records) == 5 and all(not r["error"] for r in records)
    assert len(acquired) == len(openai_server.requests) > 0
