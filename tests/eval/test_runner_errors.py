"""How the episode loop treats failures: an outage stops the run (and resume redoes the
episode); a policy bug ends only its episode and is counted."""

import json

import pytest

from recovlm.eval.motion_kind import run_episodes
from recovlm.policies.base import Decision
from recovlm.tasks import make_task
from recovlm.vlm.base import VLMError


class FlakyPolicy:
    id = "flaky"
    strategy = None

    def __init__(self, fail_on_episode: int, error: Exception):
        self.fail_on_episode, self.error, self.episode = fail_on_episode, error, -1

    def reset(self, task, seed):
        self.episode += 1

    def act(self, obs):
        if self.episode == self.fail_on_episode:
            raise self.error
        return Decision(action="stop")


@pytest.fixture(scope="module")
def task():
    t = make_task("target-reach")
    yield t
    t.close()


def test_model_outage_stops_the_run_and_resume_redoes_the_episode(task, tmp_path):
    meta = {"task": "target-reach", "policy": "flaky"}
    with pytest.raises(VLMError, match="server down"):
        run_episodes(task, FlakyPolicy(1, VLMError("server down")), 3, 0, tmp_path, meta, save_frames=False)
    log = tmp_path / "episodes.jsonl"
    assert [json.loads(line)["episode"] for line in log.read_text().splitlines()] == [0]
    summary = run_episodes(task, FlakyPolicy(-1, VLMError("x")), 3, 0, tmp_path, meta, resume=True,
                           save_frames=False)
    assert summary["episodes"] == 3
    assert [json.loads(line)["episode"] for line in log.read_text().splitlines()] == [0, 1, 2]


def test_policy_bug_ends_only_its_episode_and_is_counted(task, tmp_path):
    meta = {"task": "target-reach", "policy": "flaky"}
    summary = run_episodes(task, FlakyPolicy(0, RuntimeError("bug")), 2, 0, tmp_path, meta, save_frames=False)
    assert summary["episodes"] == 2 and summary["policy_errors"] == 1
    first = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    assert first["policy_error"] == "RuntimeError: bug"
    assert any("policy error" in e for e in first["events"])


class TwoStepsPolicy:
    """Moves once, then stops: an episode of two decisions."""
    id = "two-steps"
    strategy = None

    def reset(self, task, seed):
        self.n = 0

    def act(self, obs):
        self.n += 1
        return Decision(action=obs.actions[0] if self.n == 1 else "stop")


@pytest.mark.parametrize("frames", [False, True], ids=["no-frames", "frames"])
def test_the_last_observation_is_rendered_only_for_its_frame(task, tmp_path, monkeypatch, frames):
    """After the last step nothing reads the observation but the frame writer: without
    frames it is not rendered (a render per camera saved), with frames it is written."""
    from recovlm.eval.runner import run_episode

    real, calls = task.observe, []
    monkeypatch.setattr(task, "observe", lambda: calls.append(task.step_index) or real())
    rec = run_episode(task, TwoStepsPolicy(), 3, tmp_path / "f" if frames else None,
                      root=tmp_path)
    assert [s["action"] for s in rec["steps"]] == [task.protocol.actions[0], "stop"]
    # reset's observation, the one after the move, and (frames only) the one after "stop"
    assert len(calls) == (3 if frames else 2)
    assert bool(rec["steps"][-1]["frames"]) == frames
    if frames:
        assert (tmp_path / rec["steps"][-1]["frames"][task.cameras[0]]).is_file()
