"""The style knobs on Strategy: presets unchanged, knobs really drawn and said, strategy files."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from recovlm.perception.color import blobs
from recovlm.prompting.builder import PromptBuilder
from recovlm.prompting.strategy import (PRESETS, Strategy, get_strategy, load_strategy_file,
                                        save_strategy_file)
from recovlm.tasks.registry import make_task
from recovlm.vlm.base import ImagePart

#: the parts of the paper's presets before the style knobs existed (their identity in run folders)
PAPER_PARTS = {"visual_elements", "action_space", "decompose_detector_corrector", "decompose_axes",
               "view_labels", "action_arrows", "detector_scope", "summary_in_conversation",
               "axis_combination", "stop_ends_episode", "analysis_field"}


def test_presets_keep_their_parts():
    for name, s in PRESETS.items():
        assert set(s.parts()) == PAPER_PARTS, name
        assert s.element_style.is_default and s.model_params() == {}


def test_spec_strings_take_numeric_and_choice_knobs():
    s = get_strategy("full+marker_scale=2.5+grid=4+position_wording=absolute")
    assert (s.marker_scale, s.grid, s.position_wording) == (2.5, 4, "absolute")
    assert s.parts()["marker_scale"] == 2.5 and "marker_color" not in s.parts()
    with pytest.raises(ValueError, match="marker_scale must be within"):
        get_strategy("full+marker_scale=99")
    with pytest.raises(ValueError, match="must be a number"):
        get_strategy("full+grid=many")
    with pytest.raises(ValueError, match="did you mean 'marker_scale'"):
        get_strategy({"base": "full", "marker_scal": 2})


def _first_query(strategy: Strategy, seed: int = 3):
    env = make_task("target-reach-wide")  # a physical marker with a stated size
    env.set_visual_elements(True if strategy.visual_elements else ("goal_area",))
    env.set_element_style(strategy.element_style)
    q = PromptBuilder(env, strategy).plan(env.reset(seed))[0]
    env.close()
    image = next(p.image for m in q.messages for p in m.parts if isinstance(p, ImagePart))
    return np.asarray(image), "\n".join(t["text"] for t in q.texts())


def test_marker_scale_and_colour_are_drawn_in_the_scene_and_said_in_the_text():
    full = get_strategy("full")
    img1, text1 = _first_query(full)
    img2, text2 = _first_query(replace(full, marker_scale=2.0))
    red1, red2 = (max(b.area for b in blobs(i, "red")) for i in (img1, img2))
    assert 3.0 < red2 / red1 < 5.0  # twice the side: about four times the area
    assert "The red square is 2.5 cm wide." in text1 and "The red square is 5 cm wide." in text2
    img3, text3 = _first_query(replace(full, marker_color="yellow"))
    assert not blobs(img3, "red") and blobs(img3, "yellow")
    assert "yellow square" in text3 and "red square" not in text3


def test_overlays_and_wording_knobs():
    s = replace(get_strategy("full"), grid=4, image_size=320, position_wording="absolute",
                instructions="Look twice.", summary_wording="brief")
    img, text = _first_query(s)
    assert img.shape[:2] == (240, 320)
    assert "Where are the blue cube and the red square in the image" in text
    assert "relative position" not in text
    assert "Look twice." in text


def test_default_style_sends_the_same_images_and_texts_as_before():
    # the knobs at their defaults change nothing: the same render, the same words
    full = get_strategy("full")
    a, ta = _first_query(full)
    b, tb = _first_query(replace(full, marker_scale=1.0, grid=0, image_size=0))
    assert np.array_equal(a, b) and ta == tb
    assert "What is the relative position of the blue cube to the red square" in ta


def test_strategy_file_round_trip_and_errors(tmp_path):
    s = replace(get_strategy("full"), name="mine", marker_scale=2.0, instructions="Be careful.")
    path = save_strategy_file(s, tmp_path / "s.yaml", provenance={"fixture": True})
    back = get_strategy(str(path))
    assert back == replace(s, name="mine")
    bad = tmp_path / "bad.yaml"
    for text, match in (("- a\n", "expected a mapping"),
                        ("recovlm_strategy: 1\nparts: {marker_scal: 2}\n", "did you mean"),
                        ("recovlm_strategy: 1\ntemplates: {system: x}\n", "unknown template"),
                        ("recovlm_strategy: 1\nparts: [1]\n", "'parts' must be a mapping"),
                        ("recovlm_strategy: 1\nparts: {grid: -3}\n", "grid must be within"),
                        ("recovlm_strategy: 1\nparts: {a: [\n", "not valid YAML")):
        bad.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_strategy_file(bad)
    with pytest.raises(ValueError, match="does not exist"):
        get_strategy(str(tmp_path / "missing.yaml"))


def test_one_task_restyled_again_and_again_comes_back_to_its_own_look():
    # the optimizer reuses one task for every trial: a style must not leak into the next
    env = make_task("target-reach-wide")  # a physical marker with a stated size
    env.reset(3)
    before = env.observe().images["top"].copy()
    for style in (replace(get_strategy("full"), marker_color="yellow", marker_scale=3.0,
                          marker_opacity=0.5), get_strategy("full")):
        env.set_element_style(style.element_style)
    after = env.observe().images["top"]
    env.close()
    assert np.array_equal(before, after)
