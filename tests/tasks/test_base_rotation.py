"""rotation, as the paper does it: the arm's base turns (joint 0), the drawn red marker on the
gripper and the detector's blue box around the bottle line up in the front view."""

import math

import numpy as np
import pytest

from recovlm.eval.runner import episode_seeds, run_episode
from recovlm.perception.color import blobs, mask
from recovlm.policies.reference import ReferencePolicy
from recovlm.tasks.base_rotation import MARKER_HALF_PX, START_OFFSET_DEG, Rotation
from recovlm.tasks.registry import make_task


@pytest.fixture(scope="module")
def task():
    t = make_task("rotation")
    yield t
    t.close()


def _base_angle(task) -> float:
    """Joint 0's angle, counter-clockwise seen from above (its axis may point down)."""
    w = task.world
    up = 1.0 if w.data.xaxis[w.base_joint][2] > 0 else -1.0
    return up * float(w.data.qpos[w.model.jnt_qposadr[w.base_joint]])


def test_protocol_is_the_papers():
    p = Rotation.protocol
    assert p.actions == ("rotate-left", "rotate-right")
    assert (p.max_steps, p.step_size, p.step_unit, p.shrink) == (10, 5.0, "deg", 0.98)
    assert Rotation.turns_base and Rotation.cameras == ("front",)


@pytest.mark.parametrize("action,sign", [("rotate-left", 1.0), ("rotate-right", -1.0)])
def test_actions_turn_the_base_and_move_the_marker_sideways(task, action, sign):
    """The base joint turns by the step (counter-clockwise for rotate-left); the gripper
    swings about the base at its reach and height, and its marker moves the way the action's
    image direction says."""
    task.reset(3)
    for expected in (5.0, 4.9):
        q0, ee0 = _base_angle(task), task.world.ee_pos()
        q_others = task.world.data.qpos[task.world.arm_qpos_adr[1:]].copy()
        u0 = task.world.project("front", task.marker_point())[0]
        out = task.step(action)
        assert math.degrees(_base_angle(task) - q0) == pytest.approx(sign * expected, abs=0.3)
        assert np.abs(task.world.data.qpos[task.world.arm_qpos_adr[1:]] - q_others).max() < 0.01
        axis = task.world.base_axis()
        ee = task.world.ee_pos()
        assert np.hypot(*(ee - axis)[:2]) == pytest.approx(np.hypot(*(ee0 - axis)[:2]), abs=1e-3)
        assert ee[2] == pytest.approx(ee0[2], abs=1e-3)
        du = task.world.project("front", task.marker_point())[0] - u0
        assert np.sign(du) == np.sign(task.effects[action].image_dirs["front"][0])
        assert out.step_size == pytest.approx(expected)


def test_metric_is_the_base_angle_from_the_aligned_bearing(task):
    """Turned by the start offset the other way the marker is in line with the box: error 0
    (to the bisection's precision), and a turn of d degrees from there is an error of d."""
    task.reset(5)
    offset = task.scenario["start_offset_deg"]
    assert START_OFFSET_DEG[0] - 2 <= task.metrics()["final_angle_error_deg"] <= START_OFFSET_DEG[1] + 2
    err0 = task.metrics()["final_angle_error_deg"]
    task.world.turn_base(math.radians(-np.sign(offset) * err0))
    assert task.metrics()["final_angle_error_deg"] < 0.3
    image = task.observe().images["front"]
    marker = blobs(image, "red", min_area=40)[0]
    (box,) = task.last_boxes["front"]
    assert marker.u == pytest.approx((box["x0"] + box["x1"]) / 2, abs=3)  # in line, as seen
    task.world.turn_base(math.radians(3.0))
    assert task.metrics()["final_angle_error_deg"] == pytest.approx(3.0, abs=0.3)


def test_the_marker_is_drawn_as_the_release_draws_it():
    t = make_task("rotation")
    try:
        image = t.reset(0).images["front"]
        red = mask(image, "red")
        ys, xs = np.nonzero(red)
        assert (xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) == (
            2 * MARKER_HALF_PX[0] + 1, 2 * MARKER_HALF_PX[1] + 1)
        assert mask(t.world.render("front"), "red").sum() == 0  # drawn, not in the scene
        t.set_visual_elements(False)
        plain = t.observe().images["front"]
        assert mask(plain, "red").sum() == 0 and mask(plain, "blue").sum() == 0
    finally:
        t.close()


@pytest.mark.slow
def test_reference_controller_meets_the_ceiling(task):
    errors = [run_episode(task, ReferencePolicy(), s)["metrics"]["final_angle_error_deg"]
              for s in episode_seeds(0, 5)]
    assert np.mean(errors) <= 2.5, errors
