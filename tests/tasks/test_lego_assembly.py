import numpy as np
import pytest

from recovlm.perception.color import mask
from recovlm.tasks.lego_assembly import HOVER_CENTER_Z, LegoAssembly
from recovlm.tasks.registry import make_task


@pytest.fixture(scope="module")
def task():
    t = make_task("lego-assembly")
    yield t
    t.close()


def test_protocol_is_the_papers():
    p = LegoAssembly.protocol
    assert p.actions == ("up", "down", "left", "right")
    assert (p.max_steps, p.step_size, p.step_unit, p.shrink) == (20, 0.002, "m", 0.98)
    assert LegoAssembly.cameras == ("top", "side")
    assert LegoAssembly.ceiling["final_distance_m"] == pytest.approx(0.001, abs=5e-5)


def test_start_misalignment_and_hover_height(task):
    for seed in range(4):
        task.reset(seed)
        d = task.metrics()["final_distance_m"]
        assert 0.0025 <= d <= 0.0205
        assert task.world.body_pos("brick")[2] == pytest.approx(HOVER_CENTER_Z, abs=3e-4)
        assert task.world.robot_contacts() == []  # held clear of the structure


@pytest.mark.parametrize("action,axis,sign", [("up", 1, 1), ("down", 1, -1), ("left", 0, 1), ("right", 0, -1)])
def test_actions_move_the_brick_the_right_way_by_the_step(task, action, axis, sign):
    task.reset(2)
    for i in range(2):
        p0 = task.world.body_pos("brick")
        task.step(action)
        moved = task.world.body_pos("brick") - p0
        expected = np.zeros(3)
        expected[axis] = sign * 0.002 * 0.98**i
        np.testing.assert_allclose(moved, expected, atol=2.5e-4)


def test_actions_move_the_brick_the_advertised_way_in_the_image(task):
    """up/down move the brick along the top view's rows, left/right along the side view's columns."""
    for action in ("up", "down", "left", "right"):
        task.reset(4)
        cam = "top" if action in ("up", "down") else "side"
        def centroid():
            ys, xs = np.nonzero(mask(task.observe().images[cam], "yellow"))
            return np.array([xs.mean(), ys.mean()])
        c0 = centroid()
        for _ in range(3):
            task.step(action)
        moved = centroid() - c0
        direction = np.array(task.effects[action].image_dirs[cam])
        assert np.dot(moved, direction) > 8.0  # a few pixels per millimetre


def test_metric_on_hand_built_states(task):
    task.reset(0)
    w = task.world
    target = task.target()
    w.move_ee(target - w.body_pos("brick"))
    assert task.metrics()["final_distance_m"] < 3e-4
    w.move_ee([0.003, -0.004, 0.0])
    assert task.metrics()["final_distance_m"] == pytest.approx(0.005, abs=3e-4)


def test_target_markers_are_switchable():
    t = make_task("lego-assembly", key_visual_elements=False)
    try:
        obs = t.reset(0)
        assert all(mask(img, "red").sum() == 0 for img in obs.images.values())
        t.set_visual_elements(True)
        assert all(mask(img, "red").sum() > 10 for img in t.observe().images.values())
    finally:
        t.close()



@pytest.mark.slow
def test_reference_controller_meets_the_threshold(task, reference_runner):
    episodes = reference_runner(task, 10)
    dists = [ep["metrics"]["final_distance_m"] for ep in episodes]
    assert np.mean(dists) <= 0.002, dists
