"""Properties every motion task shares: its Gymnasium env passes the env checker, the
reference controller acts from images alone, and an episode's frames are the same in any
process."""

import hashlib
import subprocess
import sys
import textwrap

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

from recovlm.policies.reference import ReferencePolicy
from recovlm.tasks.gym_env import GYM_IDS
from recovlm.tasks import make_task, task_ids


@pytest.mark.parametrize("gym_id", GYM_IDS)
def test_gym_env_passes_the_checker(gym_id):
    env = gym.make(gym_id)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("tid", task_ids())
def test_reference_controller_never_reads_state(tid, monkeypatch):
    """Hide the simulator after the observation: the controller still decides (twice, so the
    memory it keeps between steps is image-derived too)."""
    task = make_task(tid)
    try:
        obs = task.reset(7)
        policy = ReferencePolicy()
        policy.reset(task, 7)
        world = task.world
        monkeypatch.setattr(task, "world", None)
        decision = policy.act(obs)
        assert decision.action in (*task.protocol.actions, "stop")
        monkeypatch.setattr(task, "world", world)
        if decision.action != "stop":
            task.step(decision.action)
        obs = task.observe()
        monkeypatch.setattr(task, "world", None)
        assert policy.act(obs).action in (*task.protocol.actions, "stop")
    finally:
        monkeypatch.undo()
        task.close()


FRAME_MD5 = textwrap.dedent("""
    import hashlib, sys
    import recovlm
    from recovlm.tasks import make_task
    task = make_task(sys.argv[1])
    obs = task.reset(int(sys.argv[2]))
    first = hashlib.md5(b"".join(obs.images[c].tobytes() for c in sorted(obs.images))).hexdigest()
    task.step(task.protocol.actions[0])
    obs = task.observe()
    after = hashlib.md5(b"".join(obs.images[c].tobytes() for c in sorted(obs.images))).hexdigest()
    print(first, after)
""")


@pytest.mark.slow
def test_frames_are_the_same_in_another_process():
    """Two fresh processes, same task and seed: byte-identical first frames (and after a step)."""
    def run() -> str:
        out = subprocess.run([sys.executable, "-c", FRAME_MD5, "grasp-3d", "5"], check=True,
                             capture_output=True, text=True, timeout=300)
        return out.stdout.strip().splitlines()[-1]

    a, b = run(), run()
    assert a == b
    first, after = a.split()
    assert first != after and first != hashlib.md5(b"").hexdigest()
