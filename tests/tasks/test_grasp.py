import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from recovlm.tasks import grasp as G
from recovlm.tasks.registry import get_task_class, make_task


@pytest.fixture(scope="module")
def task3d():
    t = make_task("grasp-3d")
    yield t
    t.close()


def test_protocols_are_the_papers():
    expect = {"grasp-1d": {"up", "down"}, "grasp-2d": {"up", "down", "forward", "backward"},
              "grasp-3d": {"up", "down", "left", "right", "forward", "backward"}}
    for tid, actions in expect.items():
        p = get_task_class(tid).protocol
        assert set(p.actions) == actions
        assert (p.max_steps, p.step_size, p.shrink, p.metric) == (15, 0.04, 0.98, "success")
    assert get_task_class("grasp-3d").cameras == ("side", "top")


def test_each_action_moves_the_gripper_by_the_step(task3d):
    task3d.reset(5)
    world_dir = {"up": (0, 0, 1), "down": (0, 0, -1), "left": (0, 1, 0), "right": (0, -1, 0),
                 "forward": (1, 0, 0), "backward": (-1, 0, 0)}
    for i, action in enumerate(["backward", "up", "down", "left", "right", "forward"]):
        p0 = task3d.world.ee_pos()
        out = task3d.step(action)
        moved = task3d.world.ee_pos() - p0
        assert out.step_size == pytest.approx(0.04 * 0.98**i)
        np.testing.assert_allclose(moved, np.array(world_dir[action]) * 0.04 * 0.98**i, atol=1e-3)


def _grasp_from(task, seed: int, offset) -> tuple[dict, list[str]]:
    """Hand-built state: the gripper at pre-grasp + offset, then the grasp runs."""
    task.reset(seed)
    w = task.world
    w.teleport_ee(task._pregrasp + np.asarray(offset, float), G.HORIZONTAL)
    w.settle()
    assert task.metrics()["grasp_pose_distance_m"] == pytest.approx(np.linalg.norm(offset), abs=2e-3)
    events = []
    while not task.done:
        events += task.step("stop").events
    return task.metrics(), events


def test_grasp_at_the_pregrasp_pose_lifts_the_bottle(task3d):
    metrics, events = _grasp_from(task3d, 1, (0.0, 0.0, 0.0))
    assert metrics["success"] == 1.0 and metrics["knocked_over"] == 0.0
    assert task3d.world.body_pos("bottle")[2] > task3d._bottle_start[2] + G.MIN_RISE
    assert any("grasp succeeded" in e for e in events)


@pytest.mark.parametrize("offset", [(0.015, 0.015, 0.015), (-0.015, -0.015, -0.015)])
def test_perfect_controller_region_still_grasps(task3d, offset):
    assert _grasp_from(task3d, 2, offset)[0]["success"] == 1.0


def test_wrong_height_grasps_nothing(task3d):
    metrics, events = _grasp_from(task3d, 1, (0.0, 0.0, 0.09))
    assert metrics["success"] == 0.0
    assert any("grasp failed" in e for e in events)


def test_approaching_off_to_the_side_knocks_the_bottle_over(task3d):
    metrics, events = _grasp_from(task3d, 1, (0.0, 0.035, 0.0))
    assert metrics["success"] == 0.0 and metrics["knocked_over"] == 1.0
    assert any("knocked over" in e for e in events)


def test_start_offsets_follow_the_variant():
    t = make_task("grasp-1d")
    try:
        for seed in range(4):
            t.reset(seed)
            dx, dy, dz = t.scenario["start_offset_m"]
            assert dx == dy == 0.0 and 0.06 <= abs(dz) <= 0.30
            assert t.scenario["start_ik_error_m"] < 1e-3
    finally:
        t.close()


@pytest.mark.parametrize("cls", [G.GraspOneD, G.GraspTwoD, G.GraspThreeD])
def test_gym_env_passes_the_checker(cls):
    import recovlm.tasks.gym_env  # noqa: F401

    env = gym.make(cls.gym_id)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("tid,needed", [("grasp-1d", 9), ("grasp-2d", 9), ("grasp-3d", 8)])
def test_reference_controller_meets_the_threshold(tid, needed, reference_runner):
    task = make_task(tid)
    try:
        episodes = reference_runner(task, 10)
    finally:
        task.close()
    wins = sum(ep["metrics"]["success"] for ep in episodes)
    assert wins >= needed, [ep["events"][-2:] for ep in episodes]
