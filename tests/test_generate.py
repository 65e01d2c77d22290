"""``recovlm generate``: every failure type of both suites on every structure set at the asked
levels, run by the reference recoverer (its plan executed in physics), exported as a dataset;
a resume continues it, and a resume that asks for another generation is refused."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from recovlm.cli import app

runner = CliRunner()


def test_generate_failures_as_qa_then_resume(tmp_path):
    out = tmp_path / "gen"
    args = ["generate", "--out", str(out), "--seeds", "1", "--variation", "clean",
            "--no-motion", "--format", "qa", "--workers", "2"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    pairs = [json.loads(line) for line in (out / "dataset" / "qa.jsonl").read_text().splitlines()]
    trials = {p["trial"] for p in pairs}
    # (4 failure types + success) x 3 structure sets, for each suite
    assert len(trials) == 30 and len(pairs) == 90
    assert {p["failure_type"] for p in pairs} >= {"fail_to_pick", "collapse", "none"}
    logs = sorted((out / "runs").glob("*/episodes.jsonl"))
    assert [p.parent.name for p in logs] == ["lego-pick__reference__-__-",
                                             "lego-place__reference__-__-"]
    recovered = [json.loads(line)["metrics"]["recovered"] for p in logs
                 for line in p.read_text().splitlines()]
    assert len(recovered) == 30 and sum(recovered) >= 28  # the reference plan, executed
    res = runner.invoke(app, args + ["--resume"])
    assert res.exit_code == 0 and "0 episodes and 0 trials run" in res.output, res.output
    res = runner.invoke(app, [*args[:4], "2", *args[5:], "--resume"])
    assert res.exit_code == 2 and "asked for another generation" in res.output
