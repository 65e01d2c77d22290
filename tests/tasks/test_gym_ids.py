"""``import recovlm`` registers the Gymnasium ids, cheaply (no Gymnasium, no MuJoCo until used)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from recovlm.tasks.gym_ids import ENTRY_POINT, GYM_TASKS
from recovlm.tasks.registry import get_task_class, task_ids

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _python(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=240, env=env)


def test_the_light_table_matches_the_task_classes():
    from recovlm.tasks.gym_env import gym_id_of

    assert {tid for tid, _ in GYM_TASKS.values()} == set(task_ids())
    for gym_id, (tid, max_steps) in GYM_TASKS.items():
        assert gym_id_of(tid) == gym_id
        assert get_task_class(tid).protocol.max_steps == max_steps, tid


def test_import_recovlm_then_gymnasium_make_works_and_stays_cheap():
    proc = _python(
        "import sys\n"
        "import recovlm\n"
        "assert 'gymnasium' not in sys.modules and 'mujoco' not in sys.modules, 'not lazy'\n"
        "import gymnasium\n"
        "spec = gymnasium.spec('recovlm/TargetReach-v0')\n"
        "assert 'mujoco' not in sys.modules, 'registering imported MuJoCo'\n"
        f"assert spec.entry_point == {ENTRY_POINT!r}, spec.entry_point\n"
        "print('steps', spec.max_episode_steps)\n"
        "env = gymnasium.make('recovlm/TargetReach-v0')\n"
        "obs, info = env.reset(seed=3)\n"
        "print('obs', sorted(obs), info['seed'])\n"
        "env.close()\n")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "steps 20" in proc.stdout and "obs ['top'] 3" in proc.stdout


@pytest.mark.parametrize("first", ["gymnasium", "recovlm"])
def test_every_id_is_known_whichever_is_imported_first(first):
    second = "recovlm" if first == "gymnasium" else "gymnasium"
    proc = _python(
        f"import {first}\nimport {second}\nimport gymnasium, sys\n"
        "ids = sorted(k for k in gymnasium.registry if k.startswith('recovlm/'))\n"
        "print(','.join(ids))\n"
        "print('mujoco' in sys.modules)\n")
    assert proc.returncode == 0, proc.stderr[-2000:]
    ids, mujoco = proc.stdout.split()
    assert ids.split(",") == sorted(GYM_TASKS) and mujoco == "False"
