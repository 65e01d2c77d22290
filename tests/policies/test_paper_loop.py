"""The paper's loop is the default of the four presets (issue: the method, section 2).

Pinned here: requests per step for every task and strategy, which turns carry images, that a
summary turn continues its reasoning turn's conversation, that two misaligned axes move in
one step, and that "aligned" on every axis moves nothing without ending the episode.
"""

from __future__ import annotations

import numpy as np
import pytest

from recovlm.eval.runner import run_episode
from recovlm.policies.vlm_policy import VLMPolicy
from recovlm.prompting import PRESETS, PromptBuilder, visual_elements_for
from recovlm.prompting.axes import task_axes
from recovlm.tasks.registry import get_task_class, make_task
from recovlm.vlm.base import ImagePart
from recovlm.vlm.scripted import ScriptedClient

MOTION = ("lego-assembly", "rotation", "target-reach", "grasp-1d", "grasp-2d", "grasp-3d")
AXES = {"lego-assembly": 2, "rotation": 1, "target-reach": 2, "grasp-1d": 1, "grasp-2d": 2,
        "grasp-3d": 3}


def _plan(task_id: str, strategy: str):
    spec = PRESETS[strategy]
    task = make_task(task_id, key_visual_elements=visual_elements_for(spec, task_id))
    try:
        return PromptBuilder(task, spec).plan(task.reset(5))
    finally:
        task.close()


def _images(q) -> int:
    return sum(1 for m in q.messages for p in m.parts if isinstance(p, ImagePart))


@pytest.mark.parametrize("task_id", MOTION)
def test_requests_per_step_follow_the_release(task_id):
    n = AXES[task_id]
    expected = {"original": 1, "relative": 1, "decomposed": 2 * n, "full": 2 * n,
                "recovlm_original": 1, "recovlm_relative": 1,
                "recovlm_decomposed": 1 + n, "recovlm_full": 1 + n}
    for strategy, count in expected.items():
        plan = _plan(task_id, strategy)
        assert len(plan) == count, (task_id, strategy, [q.name for q in plan])
    full = _plan(task_id, "full")
    # per axis: the reasoning turn with that axis's image(s), then its summary turn, which
    # continues the same conversation (its images are the reasoning turn's, none added)
    for reason, summary in zip(full[::2], full[1::2]):
        assert reason.kind == "detector" and reason.schema is None and _images(reason) >= 1
        assert summary.continues == reason.name and summary.axis == reason.axis
        assert summary.messages[:len(reason.messages)] == reason.messages
        assert summary.messages[len(reason.messages)].role == "assistant"
        assert _images(summary) == _images(reason)
        assert "summarize your previous description" in summary.messages[-1].parts[0]
        assert "analysis" not in summary.schema.model_fields  # the paper's answer: the action


def test_original_has_no_reasoning_field_and_relative_names_every_axis():
    [orig] = _plan("target-reach", "original")
    assert set(orig.schema.model_fields) == {"dx", "dy", "dz"}
    [rel] = _plan("target-reach", "relative")
    assert set(rel.schema.model_fields) == {"up_down", "forward_backward"}
    assert "recovlm" not in rel.templates[0]


def _policy_step(task, strategy, answers):
    client = ScriptedClient(answers)
    policy = VLMPolicy(client, strategy, task)
    obs = task.reset(1)
    policy.reset(task, 1)
    return policy, policy.act(obs), client


def test_two_misaligned_axes_move_in_one_step():
    task = make_task("target-reach", key_visual_elements=True)
    try:
        _, decision, client = _policy_step(task, "full", [
            "the cube is below the square", '{"action": "up"}',
            "the cube is left of the square", '{"action": "forward"}'])
        assert decision.actions == ("up", "forward") and decision.action is None
        assert len(client.calls) == 4
        outcome = task.step_actions(decision.actions)
        step = task.protocol.step_at(0)
        assert outcome.action == "up+forward" and outcome.step_size == step
        # forward is +x, up is +y (table plane): one step on both, in one move
        assert outcome.requested[:3] == pytest.approx([step, step, 0.0])
        assert outcome.achieved[0] > 0.005 and outcome.achieved[1] > 0.005
    finally:
        task.close()


def test_relative_one_query_moves_every_named_axis():
    task = make_task("target-reach", key_visual_elements=("goal_area",))
    try:
        _, decision, client = _policy_step(
            task, "relative", ['{"up_down": "down", "forward_backward": "backward"}'])
        assert len(client.calls) == 1 and decision.actions == ("down", "backward")
    finally:
        task.close()


def test_aligned_everywhere_moves_nothing_and_the_episode_runs_to_its_limit():
    task = make_task("target-reach", key_visual_elements=True)
    try:
        client = ScriptedClient(default=lambda msgs: (
            '{"action": "aligned"}' if "summarize" in str(msgs[-1].parts[-1])
            else "it looks aligned"))
        policy = VLMPolicy(client, "full", task)
        ep = run_episode(task, policy, 3)
        assert ep["n_steps"] == task.protocol.max_steps and not ep["stopped_early"]
        assert all(s["action"] == "hold" for s in ep["steps"])
        assert all(np.allclose(s["achieved"], 0.0) for s in ep["steps"])
        assert ep["metrics"]["distance_m"] == pytest.approx(ep["start_metrics"]["distance_m"], abs=1e-3)
    finally:
        task.close()


def test_stop_ends_the_episode_only_when_asked():
    task = make_task("target-reach", key_visual_elements=True)
    try:
        client = ScriptedClient(default=lambda msgs: (
            '{"action": "aligned"}' if "summarize" in str(msgs[-1].parts[-1]) else "aligned"))
        ep = run_episode(task, VLMPolicy(client, "full+stop_ends_episode", task), 3)
        assert ep["n_steps"] == 1 and ep["stopped_early"]
    finally:
        task.close()


def test_every_axis_has_a_true_aligned_sentence():
    for task_id in MOTION:
        for strategy in ("full", "decomposed"):
            for q in _plan(task_id, strategy):
                text = q.messages[-1].parts[-1]
                assert '"aligned":' in text and "to within half a step" in text, (task_id, q.name)


def test_axes_of_every_task_have_cameras():
    for task_id in MOTION:
        cls = get_task_class(task_id)
        task = cls(key_visual_elements=True)
        try:
            assert len(task_axes(task)) == AXES[task_id]
        finally:
            task.close()


@pytest.mark.parametrize("strategy", ["relative", "decomposed", "full"])
def test_a_literal_reader_of_every_strategy_moves_towards_the_goal(strategy):
    """The first step's words and pixels are enough to choose the moves (the start is 10-22 cm
    off): every option line is readable and true of the image."""
    from recovlm.vlm.literal import LiteralClient

    spec = PRESETS[strategy]
    task = make_task("target-reach", key_visual_elements=visual_elements_for(spec, "target-reach"))
    try:
        policy = VLMPolicy(LiteralClient(), spec, task)
        obs = task.reset(4)
        policy.reset(task, 4)
        before = task.metrics()["distance_m"]
        decision = policy.act(obs)
        assert decision.actions, decision.info
        task.step_actions(decision.actions)
        assert task.metrics()["distance_m"] < before
    finally:
        task.close()


def test_an_unusable_answer_is_no_move_in_the_paper_loop():
    """The release parses an answer it cannot use as a zero move; here it is logged as a parse
    failure, that axis (or the whole one-query step) does not move, and the episode goes on."""
    task = make_task("target-reach", key_visual_elements=("goal_area",))
    try:
        _, decision, client = _policy_step(task, "original", ["not json", "still not json"])
        assert decision.actions == () and "no_move" in decision.info and len(client.calls) == 2
        assert decision.queries[0]["parse_failure"]
        _, decision, _ = _policy_step(task, "recovlm_original", ["not json", "still not json"])
        assert decision.action == "stop"  # recovlm's earlier loop ends the episode
    finally:
        task.close()
