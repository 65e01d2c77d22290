"""The task spec: every simulated task yields one, YAML round-trips it, and the prompt builder
makes the same queries from the spec as from the simulated task."""

from __future__ import annotations

import numpy as np
import pydantic
import pytest
import yaml

from recovlm.prompting.builder import PromptBuilder
from recovlm.prompting.strategy import get_strategy
from recovlm.spec import SpecError, TaskSpec, dump_spec, load_spec, spec_of
from recovlm.tasks.base import Observation
from recovlm.tasks.registry import get_task_class, task_ids

MY_PUSH = {
    "id": "my-push", "title": "Push", "cameras": ["top"],
    "protocol": {"actions": ["up", "down"], "max_steps": 5, "step_size": 0.03, "step_unit": "m"},
    "effects": {"up": {"translation": [0, 1, 0], "image_dirs": {"top": [0, -1]}},
                "down": {"translation": [0, -1, 0], "image_dirs": {"top": [0, 1]}}},
    "facts": {"names": {"tool": "the yellow block", "target": "the white line"}},
}


@pytest.mark.parametrize("task_id", task_ids())
def test_every_task_spec_round_trips_through_yaml(task_id):
    spec = spec_of(get_task_class(task_id))
    again = load_spec(yaml.safe_load(dump_spec(spec)))
    assert again == spec.model_copy(update={"enabled_elements": None})
    assert set(spec.protocol.actions) <= set(spec.effects)


@pytest.mark.parametrize("task_id", ["target-reach", "lego-assembly"])
@pytest.mark.parametrize("strategy", ["original", "relative", "full"])
def test_builder_from_spec_equals_builder_from_task(task_id, strategy):
    """No simulator is needed for the prompts: the spec alone gives the same queries."""
    from recovlm.prompting.builder import visual_elements_for

    s = get_strategy(strategy)
    task = get_task_class(task_id)(key_visual_elements=visual_elements_for(s, task_id))
    try:
        obs = task.reset(0)
        from_task = [q.describe() for q in PromptBuilder(task, s).plan(obs)]
        spec = load_spec(yaml.safe_load(dump_spec(spec_of(task)))).with_elements(
            task.enabled_elements)
        from_spec = [q.describe() for q in PromptBuilder(spec, s).plan(obs)]
    finally:
        task.close()
    assert from_spec == from_task


def test_yaml_only_task_builds_prompts_with_its_own_words(tmp_path):
    path = tmp_path / "my-push.yaml"
    path.write_text(yaml.safe_dump(MY_PUSH))
    spec = load_spec(path)
    obs = Observation(images={"top": np.zeros((48, 64, 3), np.uint8)}, step=0,
                      step_size=0.03, step_unit="m", actions=("up", "down"), task_id="my-push")
    queries = PromptBuilder(spec, get_strategy("full")).plan(obs)
    text = "\n".join(t["text"] for q in queries for t in q.texts())
    assert "the yellow block" in text and "the white line" in text
    assert "towards the top of the image" in text  # the action's meaning from image_dirs
    assert [q.name for q in queries] == ["detector:up/down", "correction:up/down"]


def test_move_for_combines_actions_with_the_shrinking_step():
    spec = load_spec(MY_PUSH)
    move, yaw = spec.move_for(("up",), 2)
    assert move == pytest.approx((0.0, 0.03 * 0.98**2, 0.0)) and yaw == 0.0
    with pytest.raises(ValueError, match="unknown action"):
        spec.move_for(("left",), 0)


@pytest.mark.parametrize("change, message", [
    ({"protocol": {"actions": ["up", "left"], "max_steps": 5, "step_size": 0.03,
                   "step_unit": "m"}}, "have no entry under effects"),
    ({"effects": {"up": {"translation": [0, 1, 0], "image_dirs": {"side": [0, -1]}},
                  "down": {"translation": [0, -1, 0]}}}, "not in cameras"),
    ({"effects": {"up": {"translation": [0, 0, 0]}, "down": {"translation": [0, -1, 0]}}},
     "must move"),
    ({"protocol": {"actions": ["up", "down"], "max_steps": 0, "step_size": 0.03,
                   "step_unit": "m"}}, "protocol.max_steps"),
    ({"workspace": [[0, 0, 0], [1, -1, 1]]}, "every min below its max"),
    ({"colour": "red"}, "colour"),
])
def test_bad_specs_say_which_field(change, message):
    with pytest.raises(SpecError, match=message):
        load_spec({**MY_PUSH, **change})


def test_bad_spec_files(tmp_path):
    with pytest.raises(SpecError, match="cannot read task spec"):
        load_spec(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("id: [unclosed")
    with pytest.raises(SpecError, match="not valid YAML"):
        load_spec(bad)
    bad.write_text("- a list")
    with pytest.raises(SpecError, match="is a mapping"):
        load_spec(bad)


def test_spec_is_typed_and_frozen():
    spec = load_spec(MY_PUSH)
    assert isinstance(spec, TaskSpec)
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        spec.id = "other"


def test_a_spec_file_with_yaml_aliases_is_refused(tmp_path):
    """Task specs are read like sweep configs: no anchors or aliases (the nested-alias bomb)."""
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text('a: &a ["x", "x"]\nb: &b [*a, *a]\nc: [*b, *b]\n')
    with pytest.raises(SpecError, match="anchors"):
        load_spec(bomb)
