"""Strategies, answer models, templates and the query builder (no model, no network)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from recovlm.prompting import (ANALYSIS_PLACEHOLDER, PRESETS, ContinuousMove, ContinuousRotation,
                               PromptBuilder, Strategy, action_model, axis_action_model,
                               get_strategy, task_axes, visual_elements_for)
from recovlm.prompting.visual import annotate
from recovlm.tasks import get_task_class, make_task
from recovlm.vlm.base import ImagePart

from .stubs import RotationStub, TwoViewStub


@pytest.fixture(scope="module")
def target_reach():
    tasks = {}

    def get(strategy: str):
        spec = get_strategy(strategy)
        ve = visual_elements_for(spec, "target-reach")
        if ve not in tasks:
            tasks[ve] = make_task("target-reach", key_visual_elements=ve)
        task = tasks[ve]
        return task, task.reset(3), PromptBuilder(task, spec)

    yield get
    for t in tasks.values():
        t.close()


def user_text(q) -> str:
    return "\n".join(t["text"] for t in q.texts())


def n_images(q) -> int:
    return sum(isinstance(p, ImagePart) for m in q.messages for p in m.parts)


# ----------------------------------------------------------------- strategies
def test_presets_are_the_ablation_ladder():
    o, r, d, f = (PRESETS[k] for k in ("original", "relative", "decomposed", "full"))
    assert (o.action_space, o.visual_elements, o.decompose_detector_corrector, o.decompose_axes) \
        == ("continuous", False, False, False)
    assert (r.action_space, r.visual_elements, r.decompose_detector_corrector) == ("discrete", False, False)
    assert d.decompose_detector_corrector and d.decompose_axes and not d.visual_elements
    assert f == Strategy("full", True, "discrete", True, True)


def test_strategy_specs_and_dicts():
    s = get_strategy("relative+axes")
    assert s.decompose_axes and not s.decompose_detector_corrector and s.action_space == "discrete"
    assert not get_strategy("full-kve").visual_elements
    assert get_strategy("original+detector").decompose_detector_corrector
    assert get_strategy({"base": "relative", "name": "mine", "action_arrows": True}).action_arrows
    with pytest.raises(ValueError, match="unknown prompt strategy"):
        get_strategy("nope")
    with pytest.raises(ValueError, match="unknown strategy part"):
        get_strategy("relative+bogus")
    with pytest.raises(ValueError):
        Strategy(action_space="polar")


def test_visual_elements_per_strategy():
    assert visual_elements_for(PRESETS["full"], "target-reach") is True
    # the original scene keeps its green goal area; the red square etc. are the optimization
    for k in ("original", "relative", "decomposed"):
        assert visual_elements_for(PRESETS[k], "target-reach") == ("goal_area",)
    assert visual_elements_for(PRESETS["relative"], None) is False


# ----------------------------------------------------------------- answer models
def test_answer_models_are_per_task_literals():
    model = action_model("target-reach", ("up", "down", "forward", "backward"))
    assert model.model_validate({"action": "stop"}).action == "stop"
    with pytest.raises(ValidationError):
        model.model_validate({"action": "left"})
    assert model.model_json_schema()["properties"]["action"]["enum"] == \
        ["up", "down", "forward", "backward", "stop"]
    ax = task_axes(TwoViewStub.make())[0]
    m = axis_action_model(ax)
    assert m.model_validate({"action": "aligned"}).offset == "small"
    with pytest.raises(ValidationError):
        m.model_validate({"action": "left"})
    assert ContinuousMove.model_validate({"dx": 0.1, "dy": 0, "dz": 0}).dx == 0.1
    assert ContinuousRotation.model_validate({"dyaw_deg": -3}).dyaw_deg == -3


# ----------------------------------------------------------------- axes, generic tasks
def test_axes_and_their_cameras_come_from_image_dirs():
    axes = task_axes(TwoViewStub.make())
    assert [(a.name, a.cameras) for a in axes] == [("up/down", ("top",)), ("left/right", ("side",))]
    cls = get_task_class("target-reach")
    tr = task_axes(cls.__new__(cls))  # class-level facts only: no world needed
    assert [a.name for a in tr] == ["up/down", "forward/backward"]
    rot = task_axes(RotationStub.make())
    assert [(a.name, a.yaw) for a in rot] == [("rotate-left/rotate-right", 1.0)]


def test_two_view_task_per_axis_images_and_labels():
    task = TwoViewStub.make()
    b = PromptBuilder(task, PRESETS["recovlm_full"])
    plan = b.plan(task.obs())
    assert [q.name for q in plan] == ["detector", "correction:up/down", "correction:left/right"]
    det, cu, cl = plan
    assert [i["camera"] for i in det.images] == ["top", "side"] and n_images(det) == 2
    assert all(i["annotated"] for i in det.images)  # view labels when several images
    assert [i["camera"] for i in cu.images] == ["top"] and [i["camera"] for i in cl.images] == ["side"]
    text = user_text(det)
    assert "the red tape on the gripper" in text and "target squares" in text
    assert 'judge it in the "top" image' in text
    # the detector lists every axis separately (1D reasoning)
    assert "1. up/down" in text and "2. left/right" in text
    assert ANALYSIS_PLACEHOLDER in user_text(cu) and cu.uses_analysis


def test_rotation_task_continuous_and_discrete():
    task = RotationStub.make(elements=False)
    q = PromptBuilder(task, PRESETS["recovlm_original"]).single(task.obs())
    assert q.schema is ContinuousRotation and "dyaw_deg" in user_text(q)
    q = PromptBuilder(task, PRESETS["recovlm_relative"]).single(task.obs())
    assert "counter-clockwise" in user_text(q)
    assert q.schema.model_json_schema()["properties"]["action"]["enum"] == \
        ["rotate-left", "rotate-right", "stop"]


# ----------------------------------------------------------------- target-reach prompts
def test_original_prompt(target_reach):
    task, obs, b = target_reach("recovlm_original")
    [q] = b.plan(obs)
    text = user_text(q)
    assert q.schema is ContinuousMove and n_images(q) == 1
    assert "How to move the blue cube to the green box?" in text
    assert "metres" in text and "dz: cannot move" in text
    assert "red square" not in text and "Key visual elements" not in text
    assert task.enabled_elements == ("goal_area",)


def test_relative_prompt(target_reach):
    task, obs, b = target_reach("recovlm_relative")
    [q] = b.plan(obs)
    text = user_text(q)
    assert "What is the relative position of the blue cube to the green box" in text
    assert '"up": moves the blue cube towards the top of the image' in text
    assert '"forward": moves the blue cube towards the right of the image' in text
    assert q.schema.__name__.startswith("Action_")


def test_decomposed_and_full_prompts(target_reach):
    _, obs, b = target_reach("recovlm_decomposed")
    plan = b.plan(obs)
    assert [(q.kind, q.schema is None) for q in plan] == \
        [("detector", True), ("correction", False), ("correction", False)]
    assert "red square" not in " ".join(user_text(q) for q in plan)
    task, obs, b = target_reach("recovlm_full")
    plan = b.plan(obs)
    assert set(task.enabled_elements) == {"goal_area", "target_marker"}  # no gripper tape (paper)
    for q in plan:
        t = user_text(q)
        assert "Key visual elements" in t and "red square" in t
    assert "relative position of the blue cube to the red square" in user_text(plan[0])


def test_templates_are_files_and_overridable(tmp_path, target_reach):
    task, obs, _ = target_reach("recovlm_relative")
    (tmp_path / "motion" / "target-reach").mkdir(parents=True)
    (tmp_path / "motion" / "target-reach" / "relative.j2").write_text("CUSTOM {{ tool }}")
    q = PromptBuilder(task, PRESETS["recovlm_relative"], prompt_dir=str(tmp_path)).single(obs)
    assert q.messages[-1].parts[-1] == "CUSTOM the blue cube"
    assert q.templates[1] == "motion/target-reach/relative.j2"


def test_overlays_do_not_touch_the_render():
    img = np.zeros((120, 160, 3), np.uint8)
    out = annotate(img, label="top camera", arrows={"up": (0, -1), "right": (1, 0)})
    assert img.sum() == 0 and out.sum() > 0 and out.shape == img.shape
    assert annotate(img) is img


# ----------------------------------------------------------------- dry run
@pytest.mark.parametrize("strategy,n", [("recovlm_original", 1), ("recovlm_relative", 1), ("recovlm_decomposed", 3), ("recovlm_full", 3)])
def test_dry_run_writes_every_query(tmp_path, strategy, n):
    from typer.testing import CliRunner

    from recovlm.cli import app

    res = CliRunner().invoke(app, ["prompts", "target-reach", "--strategy", strategy, "--seed", "4",
                                   "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    index = json.loads((tmp_path / "index.json").read_text())
    assert len(index["queries"]) == n
    for q in index["queries"]:
        txt = (tmp_path / q["text"]).read_text()
        body = json.loads((tmp_path / q["json"]).read_text())
        images = [p["image"] for m in body["messages"] for p in m["parts"] if isinstance(p, dict)]
        assert len(images) == q["images"] == 1 and all((tmp_path / i).is_file() for i in images)
        if q["depends_on_detector"]:
            assert "NOTE: this query depends on the answer of the Failure Detector" in txt
            assert ANALYSIS_PLACEHOLDER in txt and body["analysis_placeholder"]
        assert (body["schema"] is None) == (q["kind"] == "detector")
    assert index["visual_elements"] == (["goal_area", "target_marker"]
                                        if strategy == "recovlm_full" else ["goal_area"])
