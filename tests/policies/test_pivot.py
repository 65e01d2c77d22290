"""``--policy pivot``: candidate moves drawn as numbered circles where the tool would be, the
model picks, the sampler refits; the literal answerer reads the circles from the pixels."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.policies.factory import make_policy
from recovlm.policies.pivot import RADIUS, draw_candidates
from recovlm.tasks import make_task
from recovlm.vlm.literal import _numbered_circles

runner = CliRunner()


def _run(tmp_path, task: str) -> list[dict]:
    out = tmp_path / task
    res = runner.invoke(app, ["run", task, "--policy", "pivot", "--vlm", "literal:",
                              "--episodes", "3", "--seed", "5", "--no-frames", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def test_pivot_with_the_literal_answerer_reaches_the_target(tmp_path):
    eps = _run(tmp_path, "target-reach")
    assert np.mean([e["metrics"]["coverage"] for e in eps]) >= 0.8
    for e in eps:
        assert e["n_steps"] == 20 and e["policy_error"] is None
        for s in e["steps"]:
            picks = [q for q in s["queries"] if q["choice"] is not None]
            assert all(not q["parse_failure"] for q in s["queries"])
            if picks:  # the step's move is the last pick (before the task's clipping)
                last = picks[-1]
                pick = last["candidates"][str(last["choice"])]
                assert s["decision"]["move_m"] == pytest.approx(pick[:3]) and pick[3] == 0


def test_pivot_grasps_in_2d(tmp_path):
    eps = _run(tmp_path, "grasp-2d")
    assert sum(e["metrics"]["success"] for e in eps) >= 2


def test_the_circles_are_where_the_tool_would_be_and_are_read_back():
    """Each circle is the camera's projection of the tool's point moved by its candidate; a
    reader of the pixels finds every number at its circle."""
    policy = make_policy("pivot", vlm="literal:", task="grasp-3d")
    task = make_task("grasp-3d", key_visual_elements=policy.visual_elements)
    try:
        obs = task.reset(3)
        policy.reset(task, 3)
        moves = policy._sample(obs, np.zeros(4), obs.step_size, 0)
        assert len(moves) >= 3 and np.allclose(moves[1], 0.0)  # 1: no move
        for cam in task.cameras:
            p = task.tool_point(cam)
            tips = {n: tuple(task.world.project(cam, p + m[:3])) for n, m in moves.items()}
            assert all(np.allclose(policy._tip(cam, m), tips[n]) for n, m in moves.items())
            drawn = draw_candidates(obs.images[cam], tuple(task.world.project(cam, p)), tips)
            read = _numbered_circles(drawn)
            for n, tip in tips.items():
                if n in read:
                    assert np.hypot(*(read[n] - np.round(tip))) <= 1.0
            assert len(read) >= len(tips) - 1  # (a circle on the red marker may be cut)
            if cam == "side":  # the tool's own point is the drawn marker's
                assert np.hypot(*(task.world.project(cam, p) - np.array(task.marker_px(cam)))) < 1.5
    finally:
        task.close()


def test_every_digit_is_read_on_a_plain_background():
    image = np.full((120, 240, 3), 90, np.uint8)
    tips = {n: (20.0 + 24 * (n - 1), 60.0) for n in range(1, 10)}
    read = _numbered_circles(draw_candidates(image, (120.0, 110.0), tips))
    assert sorted(read) == list(range(1, 10))
    assert all(np.hypot(*(read[n] - np.array(tips[n]))) <= 1.0 for n in tips)
    assert 2 * RADIUS + 2 <= 24  # the spacing the policy keeps


def test_a_turn_of_the_base_lands_the_tool_where_its_circle_says():
    """rotation (the paper's) turns the base: a candidate turn's circle is where the marker
    is after that turn, executed."""
    policy = make_policy("pivot", vlm="literal:", task="rotation")
    task = make_task("rotation", key_visual_elements=policy.visual_elements)
    try:
        task.reset(2)
        policy.reset(task, 2)
        turn = np.array([0.0, 0.0, 0.0, 4.0])
        before, predicted = policy._tip("front", np.zeros(4)), policy._tip("front", turn)
        task.move_continuous((0.0, 0.0, 0.0), 4.0)
        after = task.world.project("front", task.tool_point("front"))
        assert np.hypot(*(predicted - after)) < 2.0  # pixels
        assert np.hypot(*(predicted - before)) > 10  # and it moved
    finally:
        task.close()


def test_pivot_turns_the_base_to_the_target(tmp_path):
    eps = _run(tmp_path, "rotation")
    assert np.mean([e["metrics"]["final_angle_error_deg"] for e in eps]) < 3.0


@pytest.mark.parametrize("args,match", [
    (["rotation-wrist", "--vlm", "literal:"], "rotation-wrist turns the gripper in place"),
    (["target-reach"], "--policy pivot needs a model"),
])
def test_what_pivot_cannot_do_is_one_line(tmp_path, args, match):
    res = runner.invoke(app, ["run", *args, "--policy", "pivot", "--out", str(tmp_path)])
    assert res.exit_code != 0 and match in res.output and "Traceback" not in res.output
