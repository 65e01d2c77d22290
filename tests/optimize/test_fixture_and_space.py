"""The perception-limited fixture answerer and the search space file."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from recovlm.eval.runner import run_episode
from recovlm.optimize.space import load_space
from recovlm.perception.color import blobs
from recovlm.policies.vlm_policy import VLMPolicy
from recovlm.prompting.strategy import get_strategy
from recovlm.tasks.registry import make_task
from recovlm.vlm.base import Message
from recovlm.vlm.factory import make_client
from recovlm.vlm.limited import (RELATIVE_RULE, LimitedLiteralClient, hide_small_blobs,
                                 image_tokens, parse_params, planted_optimum)


def test_small_marker_blobs_are_not_seen_large_ones_are():
    img = np.full((120, 160, 3), 200, np.uint8)
    img[10:20, 10:20] = (230, 10, 10)  # 100 px red: hidden
    img[50:80, 50:80] = (230, 10, 10)  # 900 px red: kept
    img[90:95, 100:105] = (20, 40, 230)  # blue is not a marker colour: kept
    seen = hide_small_blobs(img, 400)
    areas = sorted(b.area for b in blobs(seen, "red"))
    assert areas == [900] and blobs(seen, "blue")


def test_params_and_token_rule():
    assert parse_params("min_blob_px=100")["min_blob_px"] == 100
    with pytest.raises(ValueError, match="unknown parameter 'size'"):
        parse_params("size=3")
    assert image_tokens((480, 640), None) == 85 + 170 * 2 and image_tokens((240, 320), "low") == 85
    assert isinstance(make_client("literal-limited:flip_percent=0"), LimitedLiteralClient)


def _coverage(spec: str, seed: int) -> float:
    s = get_strategy(spec)
    env = make_task("target-reach-wide")  # the planted limits are set on the wide goal
    policy = VLMPolicy(make_client("literal-limited:"), s, env)
    try:
        return run_episode(env, policy, seed)["metrics"]["coverage"]
    finally:
        env.close()


def test_the_planted_limits_bite_and_the_planted_optimum_solves_it():
    # seed 101: the paper's full fails (its 2.5 cm marker is too small for this reader), the
    # same prompt with a marker twice the size solves it
    assert _coverage("full", 101) == 0.0
    assert _coverage("full+marker_scale=2", 101) == pytest.approx(1.0)
    assert planted_optimum(get_strategy("full+marker_scale=3"))
    assert not planted_optimum(get_strategy("full"))
    assert not planted_optimum(get_strategy("full+marker_scale=3+position_wording=absolute"))
    assert planted_optimum(replace(get_strategy("full+marker_scale=3+position_wording=absolute"),
                                   instructions=RELATIVE_RULE))
    assert not planted_optimum(get_strategy("full+marker_scale=3+image_size=320"))
    assert not planted_optimum(get_strategy("full-decompose_axes+marker_scale=3"))
    assert not planted_optimum(get_strategy("full+marker_scale=3+marker_opacity=0.4"))


def test_reflection_rule_adds_the_relative_sentence_only_on_bad_feedback():
    client = LimitedLiteralClient()
    head = "You improve the instructions that a vision-language model reads.\n"
    prompt = head + "Current instructions:\n```\nBe precise.\n```\nFeedback: the move made it worse\n"
    assert client.complete([Message.user(prompt)]).text == f"```\nBe precise. {RELATIVE_RULE}\n```"
    calm = head + "Current instructions:\n```\nBe precise.\n```\nFeedback: no change\n"
    assert client.complete([Message.user(calm)]).text == "```\nBe precise.\n```"


def test_shipped_space_loads_and_proposes_strategies():
    import optuna

    space = load_space()
    assert space.start == "full" and "marker_scale" in space.knobs
    study = optuna.create_study(direction="maximize")
    study.enqueue_trial(space.start_params())
    s0 = space.suggest(study.ask())
    assert s0.parts() == get_strategy("full").parts()  # trial 0 is the start strategy
    s1 = space.suggest(study.ask())
    assert 0.5 <= s1.marker_scale <= 4.0 and s1.image_size in (0, 480, 320)


@pytest.mark.parametrize("text, match", [
    ("knobs: {marker_scal: {low: 1, high: 2}}", "did you mean 'marker_scale'"),
    ("knobs: {grid: {choices: [3, many]}}", "knob 'grid'"),
    ("knobs: {grid: {low: 1}}", "low <= high"),
    ("knobs: {instructions: {choices: [a]}}", "free text"),
    ("knobs: {}\ntext: {evolve: [system]}", "not a free-text part"),
    ("knobs: {grid: {choices: [0]}}\nstart: fulll", "did you mean 'full'"),
])
def test_bad_space_files_are_clear_errors(tmp_path, text, match):
    path = tmp_path / "space.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_space(path)


def test_search_finds_the_planted_optimum_within_six_trials(tmp_path):
    """Optuna over two knobs the fixture's limits depend on (four points), from the paper's
    marker size and absolute wording: within six trials of three episodes each the best
    trial has the planted settings and beats the start. A FIXTURE, not a result."""
    from recovlm.optimize.evaluate import BudgetMeter, Evaluator
    from recovlm.optimize.search import run_search
    from recovlm.vlm.cache import ResponseCache

    path = tmp_path / "space.yaml"
    path.write_text("start: relative+visual_elements+decompose_axes+position_wording=absolute\n"
                    "knobs:\n  marker_scale: {choices: [1.0, 3.0]}\n"
                    "  position_wording: {choices: [absolute, relative]}\n")
    space = load_space(path)
    meter = BudgetMeter(max_calls=2000)
    train = Evaluator("train", {"target-reach": 1.0}, [101, 102, 103], "literal-limited:", tmp_path,
                      meter, cache=ResponseCache(tmp_path / "cache.sqlite"))
    try:
        study = run_search(space, train, meter, tmp_path, trials=6, resume=False, log=lambda m: None)
    finally:
        train.close()
    best = study.best_trial
    assert best.params == {"marker_scale": 3.0, "position_wording": "relative"}
    assert best.value > study.trials[0].value
    assert planted_optimum(replace(space.start_strategy(), **best.params))
    assert meter.calls <= 2000
