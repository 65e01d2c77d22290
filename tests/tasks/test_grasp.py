import mujoco
import numpy as np
import pytest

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


# ----------------------------------------------------------------- blind policies and cheats
def _blind_wins(tid: str, policy: str, n: int = 20) -> tuple[int, list[str]]:
    """Successes of a policy that never looks: one action every step, or a seeded random one."""
    from recovlm.eval.runner import episode_seeds

    task = make_task(tid)
    wins, events = 0, []
    try:
        for seed in episode_seeds(0, n):
            task.reset(seed)
            rng = np.random.default_rng(seed)
            while not task.done:
                action = str(rng.choice(task.protocol.actions)) if policy == "random" else policy
                events += task.step(action).events
            wins += int(task.metrics()["success"])
    finally:
        task.close()
    return wins, events


@pytest.mark.slow
@pytest.mark.parametrize("tid,action", [(cls.id, a) for cls in (G.GraspOneD, G.GraspTwoD, G.GraspThreeD)
                                        for a in cls.protocol.actions])
def test_a_constant_action_does_not_grasp(tid, action):
    """Pressing one action until the budget ends must not find the grasp pose (no hidden floor,
    wall or shelf that stops the hand there)."""
    wins, _ = _blind_wins(tid, action)
    assert wins <= 2, f"{tid}: always-{action} grasped {wins}/20"


@pytest.mark.slow
@pytest.mark.parametrize("tid", ["grasp-1d", "grasp-2d", "grasp-3d"])
def test_a_random_policy_stays_near_chance(tid):
    wins, _ = _blind_wins(tid, "random")
    assert wins <= 8, f"{tid}: a random policy grasped {wins}/20 (the reference needs 18/20)"


def test_the_bottom_bottle_is_far_above_the_table():
    """The table may not act as a floor inside the grasp tolerance (5 cm below the middle)."""
    bottom_middle = G.BOARD_TOPS[0] + G.BOTTLE_HEIGHT / 2
    floor = G.GraspTask.workspace[0][2]
    assert G.BOARD_TOPS[0] >= 0.10
    assert bottom_middle - floor > 0.05 + 0.03  # beyond the tolerance by more than a final step
    assert G.GraspTask.workspace[1][2] - (G.BOARD_TOPS[-1] + G.BOTTLE_HEIGHT / 2) > 0.08
    for cls in (G.GraspOneD, G.GraspTwoD, G.GraspThreeD):
        assert cls.workspace == G.WORKSPACE


def test_always_down_stops_at_the_floor_clear_of_the_table():
    task = make_task("grasp-1d")
    try:
        task.reset(3)
        events, contacts = [], set()
        for _ in range(14):
            out = task.step("down")
            events += out.events
            contacts.update(out.contacts)
        assert "move cut at the workspace limit" in events
        assert task.world.ee_pos()[2] == pytest.approx(G.WORKSPACE[0][2], abs=2e-3)
        assert not any("table" in c for c in contacts)
        task.step("down")  # the last step: the grasp runs from the floor
        assert task.metrics()["success"] == 0.0
    finally:
        task.close()


def test_driving_through_the_bottle_pushes_it_and_fails():
    """grasp-2d raw seed 0, always "forward": the hand shoves the bottle into the shelf back."""
    task = make_task("grasp-2d")
    try:
        task.reset(0)
        events = []
        while not task.done:
            events += task.step("forward").events
        m = task.metrics()
        assert m["success"] == 0.0
        assert m["bottle_displacement_m"] > G.PUSH_LIMIT_M
        assert any("bottle pushed" in e for e in events)
        assert any("pushed" in e and "before the fingers closed" in e for e in events)
    finally:
        task.close()


def test_displacement_is_measured_before_the_close(task3d):
    metrics, events = _grasp_from(task3d, 1, (0.0, 0.0, 0.0))
    assert metrics["bottle_displacement_m"] < 0.005  # the approach does not shove the bottle
    metrics, events = _grasp_from(task3d, 1, (0.08, 0.0, 0.0))  # the palm runs into it
    assert metrics["success"] == 0.0 and metrics["bottle_displacement_m"] > G.PUSH_LIMIT_M
    assert any("bottle pushed" in e for e in events)


def test_the_bottle_is_a_cylinder_that_hangs_upright(task3d):
    m = task3d.world.model
    assert m.geom_type[m.geom("bottle").id] == mujoco.mjtGeom.mjGEOM_CYLINDER
    metrics, _ = _grasp_from(task3d, 1, (0.0, 0.0, 0.0))
    assert metrics["success"] == 1.0
    assert metrics["in_hand_tilt_deg"] < 10.0  # it used to hang 21-54 degrees tilted


def test_pads_stay_parallel_when_closed(task3d):
    task3d.reset(0)
    w = task3d.world
    w.set_free_body_pose("bottle", [0.7, 0.5, 0.5])  # out of the way
    w.set_gripper(True)
    for side in ("left", "right"):
        axis = w.data.geom(f"gripper/{side}_fingerpad_collision").xmat.reshape(3, 3)[:, 2]
        assert abs(axis[1]) < 0.02, axis  # the pad's long side stays along the approach axis


def test_a_bottle_hanging_too_tilted_is_no_success(task3d, monkeypatch):
    monkeypatch.setattr(G, "HAND_TILT_LIMIT_DEG", 0.0)
    metrics, events = _grasp_from(task3d, 1, (0.0, 0.0, 0.0))
    assert metrics["success"] == 0.0
    assert any("tilted in the hand" in e for e in events)


def test_pose_distance_ceiling_follows_the_step_schedule():
    final_half_step = 0.5 * 0.04 * 0.98**14
    for cls, axes in ((G.GraspOneD, 1), (G.GraspTwoD, 2), (G.GraspThreeD, 3)):
        assert cls.ceiling["grasp_pose_distance_m"] == pytest.approx(final_half_step * axes**0.5, abs=1e-4)
        assert cls.ceiling["success"] == 1.0
