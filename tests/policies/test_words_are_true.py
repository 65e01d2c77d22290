"""The words are true: a perceiver that reads only the pixels and the prompt's words, and
trusts them (the literal answerer), succeeds on every motion task under the paper's `full`
prompts and, without the key visual elements, under `decomposed` (where the words say what
the unmarked things look like). A prompt that says
something false of its images (a calibration it does not state, an action that moves the
other way, an "aligned" that is not the goal) fails here."""

from __future__ import annotations

import pytest

from recovlm.eval.runner import episode_seeds, run_episode
from recovlm.policies.vlm_policy import VLMPolicy
from recovlm.prompting import PRESETS, visual_elements_for
from recovlm.tasks.registry import make_task
from recovlm.vlm.literal import LiteralClient

BARS = {  # metric, the bar of the method issue (per episode here: every episode meets it)
    # the paper's geometry: a perfect controller is only sure of its worst case, half the last
    # step off on both axes (the task's ceiling); the wide goal covers fully from 4 cm
    "target-reach": ("coverage", lambda v: v >= 0.58),
    "target-reach-wide": ("coverage", lambda v: v >= 0.9),
    "lego-assembly": ("final_distance_m", lambda v: v <= 0.002),
    "rotation": ("final_angle_error_deg", lambda v: v <= 3.0),
    "rotation-wrist": ("final_angle_error_deg", lambda v: v <= 3.0),
    "grasp-1d": ("success", lambda v: v == 1.0),
    "grasp-2d": ("success", lambda v: v == 1.0),
    "grasp-3d": ("success", lambda v: v == 1.0),
    "grasp-3d-tape": ("success", lambda v: v == 1.0),  # the tape's words (all three axes)
}


@pytest.mark.slow
@pytest.mark.parametrize("task_id,strategy", [(t, s) for t in BARS for s in ("full", "decomposed")])
def test_literal_answerer_meets_the_bar(task_id, strategy):
    spec = PRESETS[strategy]
    task = make_task(task_id, key_visual_elements=visual_elements_for(spec, task_id))
    try:
        policy = VLMPolicy(LiteralClient(), spec, task)
        metric, ok = BARS[task_id]
        for seed in episode_seeds(77, 2):
            ep = run_episode(task, policy, seed)
            assert ep["parse_failures"] == 0
            assert ok(ep["metrics"][metric]), (task_id, seed, ep["metrics"], ep["events"])
    finally:
        task.close()
