"""``from recovlm import ...``: the few names a Python user needs, loaded on first use, enough
to run episodes into a folder and read them back typed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import recovlm

SRC = str(Path(__file__).resolve().parents[1] / "src")


def test_every_export_resolves_and_the_import_stays_cheap():
    for name in recovlm.__all__:
        assert getattr(recovlm, name) is not None, name
    assert set(recovlm.__all__) <= set(dir(recovlm))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        recovlm.nope  # noqa: B018
    code = ("import sys, recovlm; assert 'mujoco' not in sys.modules; "
            "from recovlm import load_run; assert 'mujoco' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, env={"PYTHONPATH": SRC})


def test_run_episodes_then_load_run(tmp_path):
    from recovlm import load_run, make_policy, make_task, run_episodes

    task = make_task("grasp-1d")
    try:
        summary = run_episodes(task, make_policy("reference", task="grasp-1d"), 2, 0,
                               tmp_path / "run", {"task": "grasp-1d", "policy": "reference"},
                               save_frames=False)
    finally:
        task.close()
    run = load_run(tmp_path / "run")
    assert [r.episode for r in run.records] == [0, 1]
    assert run.metric("success") == [1.0, 1.0] and run.mean["success"] == 1.0
    assert run.summary == summary and run.run["identity"]["task"] == "grasp-1d"
    with pytest.raises(FileNotFoundError, match="holds no run"):
        load_run(tmp_path / "nothing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "episodes.jsonl").write_text('{"episode": -1, "metrics": {}}\n')
    with pytest.raises(ValueError, match="line 1 is JSON but not an episode record"):
        load_run(tmp_path / "bad")
