"""``--log tensorboard|wandb``: every episode's metrics and each cell's summary sent to a
tracker as the run goes; tested offline (TensorBoard event files read back with
TensorBoard's own reader, W&B in offline mode on disk)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from recovlm.cli import app

runner = CliRunner()

CFG = """
name: tr
episodes: 2
seed: 0
save_frames: false
groups:
  - tasks: [grasp-1d]
    policies: [reference]
"""
CELL = "grasp-1d__reference__-__-"


def _scalars(logdir) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(logdir))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_bench_writes_tensorboard_events_that_read_back(tmp_path):
    pytest.importorskip("tensorboard")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CFG)
    out = tmp_path / "o"
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(out), "--log", "tensorboard", "-q"])
    assert res.exit_code == 0, res.output
    got = _scalars(out / "tensorboard")
    assert got[f"{CELL}/success"] == [(0, 1.0), (1, 1.0)]
    assert [v for _, v in got[f"{CELL}/calls"]] == [0.0, 0.0]
    assert got[f"{CELL}/summary/success"] == [(2, 1.0)]


def test_run_writes_tensorboard_events_and_a_suite_is_sent_to_bench(tmp_path):
    pytest.importorskip("tensorboard")
    out = tmp_path / "r"
    res = runner.invoke(app, ["run", "target-reach", "--episodes", "2", "--no-frames", "--out",
                              str(out), "--log", "tensorboard"])
    assert res.exit_code == 0, res.output
    got = _scalars(out / "tensorboard")
    assert len(got["target-reach/coverage"]) == 2 and "target-reach/summary/coverage" in got
    res = runner.invoke(app, ["run", "lego-pick", "--log", "tensorboard", "--out", str(out)])
    assert res.exit_code == 2 and "recovlm bench CONFIG --log tensorboard" in res.output
    res = runner.invoke(app, ["run", "target-reach", "--log", "mlflow", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "--log must be one of tensorboard, wandb" in res.output


def test_bench_logs_to_wandb_offline(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CFG)
    out = tmp_path / "o"
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(out), "--log", "wandb", "-q"])
    assert res.exit_code == 0, res.output
    runs = list((out / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 1
    data = runs[0].read_bytes()  # the run's records (protobuf): our scalars' names are in them
    assert f"{CELL}/success".encode() in data and f"{CELL}/summary/success".encode() in data
