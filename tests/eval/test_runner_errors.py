"""How the episode loop treats failures: an outage stops the run (and resume redoes the
episode); a policy bug ends only its episode and is counted."""

import json

import pytest

from recovlm.eval.runner import run_episodes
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
