"""``wording: paper``: the release's own prompts for target-reach, its two directions per axis
(no "aligned"), its free-text answers read by its keywords, and the literal answerer's ceiling
of those words (it oscillates about the goal, as the paper reports)."""

from __future__ import annotations

import json

import pytest

from recovlm.eval.runner import episode_seeds, run_episode
from recovlm.policies.vlm_policy import VLMPolicy
from recovlm.prompting import visual_elements_for
from recovlm.prompting.answers import ALIGNED
from recovlm.prompting.axes import task_axes
from recovlm.prompting.builder import PromptBuilder
from recovlm.prompting.release import (image_keywords, image_words, read_amounts, read_axis,
                                       read_directions)
from recovlm.prompting.strategy import get_strategy, with_wording
from recovlm.prompting.templates import PaperWordingError, task_facts
from recovlm.spec import spec_of
from recovlm.tasks.registry import get_task_class, make_task
from recovlm.vlm.literal import LiteralClient
from recovlm.vlm.scripted import ScriptedClient

RELEASE_RELATIVE = ("in which direction should the robot arm gripper move the blue cube it is "
                    "holding horizontally (left or right) and vertically (upward or downward)")


@pytest.fixture(scope="module")
def spec():
    return spec_of(get_task_class("target-reach"))


def test_the_cli_writes_the_release_question(tmp_path):
    """The issue's check: `recovlm prompts target-reach --strategy relative --wording paper`."""
    from typer.testing import CliRunner
    from recovlm.cli import app

    result = CliRunner().invoke(app, ["prompts", "target-reach", "--strategy", "relative",
                                      "--wording", "paper", "--seed", "0", "--out",
                                      str(tmp_path)])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "q01_single.txt").read_text().split("===== system =====")[1]
    assert RELEASE_RELATIVE in text
    assert "- (left)\n    - (right)" in text and "- (upward)\n    - (downward)" in text
    assert "aligned" not in text and "stop" not in text and "JSON" not in text
    assert "You are an assistant that helps a human determine the horizontal movements" in text


def test_image_words_follow_the_camera(spec):
    """left/right/upward/downward are what moves the cube that way in the top view."""
    assert image_words(spec) == {"upward": "up", "downward": "down", "right": "forward",
                                 "left": "backward"}


def test_the_release_parsing(spec):
    words = image_words(spec)
    keys = image_keywords(words)
    ud, fb = task_axes(spec)
    assert read_axis("The cube should go (downward).", ud, keys) == {"action": "down"}
    # its precedence: upward/above before downward, so a sentence with both reads "up"
    assert read_axis("It is above the box; move (downward)", ud, keys) == {"action": "up"}
    assert read_axis("(left)", fb, keys) == {"action": "backward"}
    assert read_axis("they look similar", fb, keys) == {"action": ALIGNED}
    assert read_axis("no idea", fb, keys) is None
    assert read_directions("Move (right, upward).", [ud, fb], words) == {
        "up/down".replace("/", "_"): "up", "forward_backward": "forward"}
    assert read_directions("right and up", [ud, fb], words) is None
    move = read_amounts("(0.1, -0.02)", spec, words)  # leftward +, clipped to 0.04 m
    assert move == pytest.approx({"dx": -0.04, "dy": -0.02, "dz": 0.0})


@pytest.mark.parametrize("preset,parts", [("original", 1), ("relative", 1), ("decomposed", 4),
                                          ("full", 4)])
def test_each_rung_uses_the_release_templates(spec, preset, parts):
    from recovlm.tasks.base import Observation
    import numpy as np

    strategy = get_strategy(with_wording(preset, "paper"))
    b = PromptBuilder(spec.with_elements(visual_elements_for(strategy, "target-reach")), strategy)
    obs = Observation(images={"top": np.zeros((480, 640, 3), np.uint8)}, step=0, step_size=0.04,
                      step_unit="m", actions=spec.protocol.actions, task_id="target-reach",
                      key_visual_elements=())
    queries = b.plan(obs)
    assert len(queries) == parts
    assert all(t.startswith("motion/target-reach/paper/") for q in queries for t in q.templates)
    assert all(q.reader is not None for q in queries if q.schema is not None)
    text = "\n".join(t["text"] for q in queries for t in q.texts())
    assert "aligned" not in text
    if preset == "full":
        assert "the target red square marker inside the green box" in text
    else:  # no red square in these images: the words never name one
        assert "red" not in text


def _refused(task: str, preset: str, shown: bool, match: str) -> None:
    """Asking ``task`` in the release's words of ``preset`` is refused with ``match``."""
    with pytest.raises(PaperWordingError, match=match):
        VLMPolicy(LiteralClient(), with_wording(preset, "paper"), task).reset(
            spec_of(get_task_class(task)).with_elements(shown), 0)


def test_a_task_without_release_words_is_refused_by_name():
    _refused("lego-assembly", "full", True, "no words for 'lego-assembly'.*rotation")
    # the release's rotation words name its key visual elements: only the full rung has them
    _refused("rotation", "decomposed", False, "name its key visual elements")


def test_the_release_rotation_words(tmp_path):
    """The paper's rotation (the base turns) in the release's words: its reasoning query and
    its summary with (left)/(right), read as the marker's move in the front view."""
    from typer.testing import CliRunner
    from recovlm.cli import app

    result = CliRunner().invoke(app, ["prompts", "rotation", "--wording", "paper", "--out",
                                      str(tmp_path)])
    assert result.exit_code == 0, result.output
    texts = "\n".join(p.read_text() for p in sorted(tmp_path.glob("q*.txt")))
    assert ("in which direction the red marker should move horizontally (left or right) to get "
            "closer to the blue detected object?") in texts
    assert "should rotate to get closer to the blue bounding box" in texts
    spec = spec_of(get_task_class("rotation"))
    assert image_words(spec) == {"right": "rotate-left", "left": "rotate-right"}


def test_the_release_grasp_words(tmp_path):
    """The grasps in the release's words (combine_3d_grasp_prompt): one reasoning query and
    summary per axis, the side view's "right for forward or left for backward" (this camera's
    right is forward), the summaries' own options, read by the release's grasp keywords."""
    from typer.testing import CliRunner
    from recovlm.cli import app

    result = CliRunner().invoke(app, ["prompts", "grasp-3d", "--wording", "paper", "--out",
                                      str(tmp_path)])
    assert result.exit_code == 0, result.output
    texts = "\n".join(p.read_text().split("===== system =====")[1]
                      for p in sorted(tmp_path.glob("q*.txt")))
    assert ("in which direction the red marker should move horizontally (right for forward or "
            "left for backward) to reach the blue bounding box?") in texts
    assert "should move vertically (upward or downward) to reach the blue bounding box?" in texts
    assert "- (forward)\n    - (backward)" in texts and "- (left)\n    - (right)" in texts
    assert "aligned" not in texts and "stop" not in texts
    assert "determine the vertical movements of a robot arm" in texts
    facts = task_facts("grasp-3d")
    keys = list(facts["paper_answer_words"].items())
    ud, lr, fb = task_axes(spec_of(get_task_class("grasp-3d")))
    assert read_axis("Move it (forward).", fb, keys) == {"action": "forward"}
    assert read_axis("(right)", fb, keys) is None  # an image word is not an action word here
    assert read_axis("(right)", lr, keys) == {"action": "right"}
    assert read_axis("It is below: (upward)", ud, keys) == {"action": "up"}
    _refused("grasp-2d", "decomposed", False, "name its key visual elements")
    _refused("grasp-2d-tape", "full", True, "no words for 'grasp-2d-tape'")


def _literal_episodes(task_id: str, preset: str, n: int) -> list[dict]:
    """``n`` episodes (run seed 0) of the literal answerer asked in the release's words."""
    strategy = get_strategy(with_wording(preset, "paper"))
    task = make_task(task_id, key_visual_elements=visual_elements_for(strategy, task_id))
    try:
        policy = VLMPolicy(LiteralClient(), strategy, task)
        return [run_episode(task, policy, s) for s in episode_seeds(0, n)]
    finally:
        task.close()


@pytest.mark.slow
def test_the_literal_answerer_grasps_in_1d_under_the_release_words():
    """The release's grasp words say "reach the blue bounding box" with no stopping point:
    in 1D the literal reader meets the box's centre row by oscillating and grasps; along the
    approach (2D, 3D) it goes for the box's centre, past the pre-grasp pose (measured in
    docs/benchmarks.md)."""
    eps = _literal_episodes("grasp-1d", "full", 2)
    assert all(ep["parse_failures"] == 0 for ep in eps)
    assert all(ep["metrics"]["success"] == 1.0 for ep in eps), [ep["events"] for ep in eps]
    answers = [q["answer"] for ep in eps for st in ep["steps"] for q in st["queries"]]
    assert all(a.endswith(("(upward).", "(downward).", "(upward)", "(downward)")) for a in answers)


def test_free_text_answers_move_the_cube_as_read():
    """A scripted model answering in the release's form: its parenthesised words are the
    move; an answer with none is no move and a logged parse failure, never retried."""
    strategy = with_wording("relative", "paper")
    task = make_task("target-reach", key_visual_elements=visual_elements_for(
        get_strategy(strategy), "target-reach"))
    try:
        client = ScriptedClient(["(right, upward)", "I am not sure."])
        policy = VLMPolicy(client, strategy, task)
        obs = task.reset(3)
        policy.reset(task, 3)
        d = policy.act(obs)
        assert set(d.actions) == {"forward", "up"}
        d = policy.act(obs)
        assert d.actions == ()
        assert d.queries[0]["parse_failure"] and d.queries[0]["attempts"] == 1
        assert d.queries[0]["read_as"] == "the release's keywords"
    finally:
        task.close()


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["relative", "decomposed", "full"])
def test_the_literal_answerer_under_the_release_words(preset):
    """The ceiling of the paper's words: every answer parses; with no "aligned" to give, the
    cube oscillates about the goal, so it ends near it (past the task's worst-case ceiling on
    average) but moves on every step."""
    eps = _literal_episodes("target-reach", preset, 3)
    assert all(ep["parse_failures"] == 0 for ep in eps)
    assert sum(ep["metrics"]["coverage"] for ep in eps) / 3 >= 0.5
    assert all(st["decision"]["actions"] for ep in eps for st in ep["steps"])  # never still
    answers = [q["answer"] for ep in eps for st in ep["steps"] for q in st["queries"]]
    assert all("aligned" not in a for a in answers)
    json.dumps(eps)  # the log stays JSON


def test_a_strategy_file_in_the_papers_words_is_labelled_so(tmp_path):
    """The wording a summary and the tables name comes from the strategy itself, so a file
    whose parts say ``wording: paper`` is labelled paper whatever its name."""
    from dataclasses import replace

    from recovlm.eval.runner import strategy_wording
    from recovlm.prompting.strategy import save_strategy_file, strategy_label, unworded

    path = save_strategy_file(replace(get_strategy("full"), name="mine", wording="paper"),
                              tmp_path / "mine.yaml")
    assert strategy_wording(str(path)) == "paper"
    assert strategy_wording("full") == "recovlm" and strategy_wording("full", "reference") is None
    assert unworded("full+wording=paper") == "full"
    assert strategy_label("full+wording=paper") == "full (paper)"
