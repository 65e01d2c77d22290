"""Kinds of jobs (:mod:`recovlm.eval.kinds`): every cell of a sweep is jobs of one kind, run
by the one executor and written by the one log (:mod:`recovlm.eval.cellrun`). A new kind is
its own module plus one line in the table: shown with a toy kind the tests add."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.kinds import KINDS, UnknownKindError, job_kind, kind_of_task
from recovlm.eval.records import read_episodes

runner = CliRunner()

TOY_CFG = """
name: toy
episodes: 4
seed: 3
save_frames: false
groups:
  - tasks: [toy-count]
    policies: [reference]
    options: {scale: 2.0}
"""
TOY_CELL = "toy-count__reference__-__-"


@pytest.fixture
def toy(monkeypatch):
    """The one line a new kind adds to the table."""
    monkeypatch.setitem(KINDS, "toy", ("tests.eval.toy_kind:TOY", ("toy-count",)))


def _bench(tmp_path, *flags: str):
    cfg = tmp_path / "toy.yaml"
    cfg.write_text(TOY_CFG)
    return runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "out"), *flags],
                         env={"COLUMNS": "200"})


@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_new_kind_runs_in_a_sweep_from_its_module_and_one_line(toy, tmp_path, workers):
    res = _bench(tmp_path, "--workers", workers)
    assert res.exit_code == 0, res.output
    cell = tmp_path / "out" / TOY_CELL
    records = read_episodes(cell / "episodes.jsonl")
    assert sorted(r["toy"] for r in records) == [0, 1, 2, 3]
    from recovlm.seeding import episode_seeds
    assert sorted(r["seed"] for r in records) == sorted(episode_seeds(3, 4))
    summary = json.loads((cell / "summary.json").read_text())
    assert summary["episodes"] == 4 and summary["scale"] == 2.0
    values = sorted(r["metrics"]["value"] for r in records)
    assert summary["metrics"]["value"]["mean"] == pytest.approx(2.0 * sum(values) / 4)
    assert json.loads((tmp_path / "out" / "status.json").read_text())["complete"] == [TOY_CELL]
    tables = (tmp_path / "out" / "tables.md").read_text()
    assert "Jobs of kind toy" in tables and "value: score" in tables  # its metrics, typed
    assert "4 toy jobs run" in res.output
    if workers == "2":  # the sweep's worker processes ran them, not this one
        import os
        assert os.getpid() not in {r["pid"] for r in records}


def test_a_new_kind_resumes_through_the_one_log(toy, tmp_path):
    assert _bench(tmp_path).exit_code == 0
    log = tmp_path / "out" / TOY_CELL / "episodes.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    log.write_text("".join(lines[:2]) + lines[2][:10])  # two kept, a torn third
    res = _bench(tmp_path, "--resume")
    assert res.exit_code == 0, res.output
    records = read_episodes(log)
    assert sorted(r["toy"] for r in records) == [0, 1, 2, 3]  # none lost, none twice
    again = _bench(tmp_path)
    assert again.exit_code != 0 and "--resume" in again.output


def test_a_new_kinds_options_are_checked_like_the_others(toy, tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(TOY_CFG.replace("scale: 2.0", "scael: 2.0"))
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "o")])
    assert res.exit_code != 0 and "scael" in res.output and "scale" in res.output


def test_the_table_names_every_kind_and_the_tasks_they_take():
    from recovlm.skills.failures import SUITES

    assert kind_of_task("target-reach") == "motion"
    assert {kind_of_task(s) for s in SUITES} == {"task-level"}
    assert set(KINDS["task-level"][1]) == set(SUITES)
    assert kind_of_task("lego-build") == "build"
    for name in KINDS:
        kind = job_kind(name)
        assert kind.name == name and kind.metrics and kind.options
        assert all(m.type in ("rate", "distance", "angle", "count", "seconds", "score")
                   for m in kind.metrics)
    with pytest.raises(UnknownKindError, match="did you mean 'motion'"):
        job_kind("motoin")
