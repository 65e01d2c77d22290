"""The crop knob (``crop: none | elements``): smaller images that keep the named things,
their pixels and their directions; the literal answerers read them as they read frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from recovlm.eval.runner import run_episode
from recovlm.policies.vlm_policy import VLMPolicy
from recovlm.prompting.builder import PromptBuilder
from recovlm.prompting.strategy import PRESETS, get_strategy, save_strategy_file
from recovlm.prompting.visual import CROP_MIN_SHARE, crop_box
from recovlm.tasks.registry import make_task
from recovlm.tasks.target_reach import CUBE_HALF, GOAL_HALF
from recovlm.vlm.base import ImagePart
from recovlm.vlm.factory import make_client


def _first(spec: str, seed: int, task: str = "target-reach-wide"):
    s = get_strategy(spec)
    env = make_task(task)
    env.set_visual_elements(True if s.visual_elements else env.scene_elements or False)
    obs = env.reset(seed)
    q = PromptBuilder(env, s).plan(obs)[0]
    image = next(np.asarray(p.image) for m in q.messages for p in m.parts
                 if isinstance(p, ImagePart))
    return env, obs, q, image


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_cropped_request_is_smaller_and_contains_the_elements(seed):
    env, obs, q, image = _first("full+crop=elements", seed)
    try:
        frame = obs.images["top"]
        x0, y0, x1, y1 = q.images[0]["crop"]
        assert image.shape[0] < frame.shape[0] and image.shape[1] < frame.shape[1]
        # a crop, not a zoom, rotation or flip: the very pixels of the frame at that box
        assert np.array_equal(image, frame[y0:y1, x0:x1, :3])
        # the frame's aspect ratio, at least the smallest share, inside the frame
        assert abs((x1 - x0) / (y1 - y0) - frame.shape[1] / frame.shape[0]) < 0.02
        assert x1 - x0 >= CROP_MIN_SHARE * frame.shape[1] - 1
        assert 0 <= x0 < x1 <= frame.shape[1] and 0 <= y0 < y1 <= frame.shape[0]
        # every corner of the goal area and of the cube (projected by the simulator) is in it
        w = env.world
        goal, cube = env.goal_xy(), w.body_pos("cube")
        corners = [(goal[0] + sx * GOAL_HALF, goal[1] + sy * GOAL_HALF, 0.0)
                   for sx in (-1, 1) for sy in (-1, 1)]
        corners += [(cube[0] + sx * CUBE_HALF, cube[1] + sy * CUBE_HALF, cube[2] + sz * CUBE_HALF)
                    for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
        for p in corners:
            u, v = w.project("top", p)
            assert x0 <= u <= x1 and y0 <= v <= y1, (p, (u, v), (x0, y0, x1, y1))
    finally:
        env.close()


def test_crop_off_by_default_and_a_frame_without_the_colours_is_sent_whole():
    for name, s in PRESETS.items():
        assert s.crop == "none" and "crop" not in s.parts() and "crop_margin" not in s.parts()
    env, obs, q, image = _first("full", 0)
    env.close()
    assert image.shape[:2] == (480, 640) and "crop" not in q.images[0]
    # the grasp task without its elements names "the gripper": no colour, so no crop
    env, obs, q, image = _first("relative+crop=elements", 0, "grasp-2d")
    env.close()
    assert image.shape[:2] == (480, 640) and q.images[0]["crop"] is None
    # a colour with no blob: no crop either (it could cut a named thing out)
    blank = np.full((480, 640, 3), 200, np.uint8)
    blank[100:140, 100:140] = (20, 40, 230)
    assert crop_box(blank, ["blue", "red"]) is None and crop_box(blank, ["blue"]) is not None


def test_directions_hold_in_the_crop():
    # a blue thing above and left of a green one stays above and left of it in the crop
    img = np.full((480, 640, 3), 200, np.uint8)
    img[200:220, 300:320] = (20, 40, 230)
    img[260:300, 360:400] = (20, 200, 40)
    x0, y0, x1, y1 = crop_box(img, ["blue", "green"], 0.05)
    from recovlm.perception.color import largest_blob
    c = img[y0:y1, x0:x1]
    b, g = largest_blob(c, "blue"), largest_blob(c, "green")
    assert b.u < g.u and b.v < g.v
    assert (b.u + x0, b.v + y0) == pytest.approx((309.5, 209.5))


def test_the_crop_knob_round_trips_through_a_strategy_file(tmp_path):
    s = replace(get_strategy("full"), name="cropped", crop="elements", crop_margin=0.2)
    path = save_strategy_file(s, tmp_path / "s.yaml")
    assert get_strategy(str(path)) == s
    assert get_strategy("full+crop=elements+crop_margin=0.2").parts()["crop_margin"] == 0.2
    with pytest.raises(ValueError, match="crop must be one of"):
        get_strategy("full+crop=tight")
    with pytest.raises(ValueError, match="crop_margin must be within"):
        get_strategy("full+crop_margin=0.9")


@pytest.mark.parametrize("vlm,spec", [("literal:", "full+crop=elements"),
                                      ("literal-limited:", "full+crop=elements+marker_scale=3")])
def test_the_literal_answerers_read_cropped_images_as_frames(vlm, spec):
    # the same answers with and without the crop (it keeps every pixel of the named things
    # and their directions), on a few episodes
    def metrics(strategy):
        env = make_task("target-reach-wide")  # the fixture's planted limits: the wide goal
        policy = VLMPolicy(make_client(vlm), get_strategy(strategy), env)
        try:
            return [run_episode(env, policy, seed)["metrics"] for seed in (0, 1)]
        finally:
            env.close()

    cropped, whole = metrics(spec), metrics(spec.replace("+crop=elements", ""))
    assert [m["coverage"] for m in cropped] == [m["coverage"] for m in whole]
    if vlm == "literal:":
        assert all(m["coverage"] > 0.9 for m in cropped)
