import cv2
import mujoco
import numpy as np
import pytest

from recovlm.perception.color import blobs, largest_blob, mask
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
@pytest.mark.parametrize("tid,needed", [("grasp-1d", 10), ("grasp-2d", 10), ("grasp-3d", 10)])
def test_reference_controller_meets_the_threshold(tid, needed, reference_runner):
    task = make_task(tid)
    try:
        episodes = reference_runner(task, 10)
    finally:
        task.close()
    wins = sum(ep["metrics"]["success"] for ep in episodes)
    assert wins >= needed, [ep["events"][-2:] for ep in episodes]


# ----------------------------------------------------------------- blind policies and cheats
@pytest.fixture(scope="module")
def blind_tasks():
    """One task per id for every blind-policy test (each episode resets the world), with its
    observation left unrendered: a policy that never looks needs no images, and the grasp
    is decided by the physics alone (a test below checks that skipping them changes
    nothing)."""
    tasks: dict = {}
    yield tasks
    for task in tasks.values():
        task.close()


def _blind_task(tasks: dict, tid: str):
    if tid not in tasks:
        task = make_task(tid)
        task.observe = lambda: None  # the blind policies below never read an observation
        tasks[tid] = task
    return tasks[tid]


def _blind_wins(task, policy: str, n: int = 20) -> tuple[int, list[str]]:
    """Successes of a policy that never looks: one action every step, or a seeded random one."""
    from recovlm.eval.runner import episode_seeds

    wins, events = 0, []
    for seed in episode_seeds(0, n):
        task.reset(seed)
        rng = np.random.default_rng(seed)
        while not task.done:
            action = str(rng.choice(task.protocol.actions)) if policy == "random" else policy
            events += task.step(action).events
        wins += int(task.metrics()["success"])
    return wins, events


def test_blind_episodes_do_not_depend_on_the_unrendered_observation(blind_tasks):
    seen = make_task("grasp-2d")
    try:
        assert _blind_wins(seen, "random", n=2) == \
            _blind_wins(_blind_task(blind_tasks, "grasp-2d"), "random", n=2)
    finally:
        seen.close()


@pytest.mark.slow
@pytest.mark.parametrize("tid,action", [(cls.id, a) for cls in (G.GraspOneD, G.GraspTwoD, G.GraspThreeD)
                                        for a in cls.protocol.actions])
def test_a_constant_action_does_not_grasp(tid, action, blind_tasks):
    """Pressing one action until the budget ends must not find the grasp pose (no hidden floor,
    wall or shelf that stops the hand there): at most one of ten scenes (the random policy
    below, whose episodes differ more, gets twenty)."""
    wins, _ = _blind_wins(_blind_task(blind_tasks, tid), action, n=10)
    assert wins <= 1, f"{tid}: always-{action} grasped {wins}/10"


@pytest.mark.slow
@pytest.mark.parametrize("tid", ["grasp-1d", "grasp-2d", "grasp-3d"])
def test_a_random_policy_stays_near_chance(tid, blind_tasks):
    wins, _ = _blind_wins(_blind_task(blind_tasks, tid), "random")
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


# ------------------------------------------------ the pre-grasp pose is the prompt's alignment
# raw episode seeds: grasp-2d 11, 1, 0 put the bottle on the bottom, middle and top board;
# grasp-3d 34, 3, 1, 10 put it at y = -0.06, -0.05, 0.00, +0.055 m
ALIGNED_CASES = [("grasp-2d", 11), ("grasp-2d", 1), ("grasp-2d", 0),
                 ("grasp-3d", 34), ("grasp-3d", 3), ("grasp-3d", 1), ("grasp-3d", 10)]


def _at_pregrasp(task, seed):
    task.reset(seed)
    task.world.teleport_ee(task._pregrasp, G.HORIZONTAL)
    task.world.settle()
    return task.observe()


def _pixel_alignment(task, obs) -> dict[str, float]:
    """The prompt's alignment read off the frames by colour alone, as a pixel reader would: the
    blue outline in the frame the policy gets, the red tape in the same frame rendered
    without the outline (its left side is drawn where the tape ends)."""
    raw = {cam: task.world.render(cam) for cam in task.cameras}
    out = {}
    bx0, by0, bx1, by1 = largest_blob(obs.images["side"], "blue", min_area=60).bbox
    tape = largest_blob(raw["side"], "red", min_area=3)
    out["side_gap_cols"] = bx0 - tape.bbox[2]  # columns between the tape's end and the outline
    out["side_row_px"] = tape.v - (by0 + by1 - 1) / 2
    # the tape facing the camera alone (thin slivers of the far finger's tape removed)
    red = mask(raw["side"], "red").astype(np.uint8)
    opened = cv2.morphologyEx(red, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, cents = cv2.connectedComponentsWithStats(opened, connectivity=8)
    near = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    out["side_row_near_tape_px"] = cents[near][1] - (by0 + by1 - 1) / 2
    # in the frame the policy gets the tape is whole, just left of the outline
    seen = largest_blob(obs.images["side"], "red", min_area=3)
    out["side_seen_area_ratio"] = seen.area / tape.area
    if "top" in obs.images:
        tx0, _, tx1, _ = largest_blob(obs.images["top"], "blue", min_area=60).bbox
        tapes = blobs(obs.images["top"], "red", min_area=3)[:2]
        out["top_col_px"] = (tapes[0].u + tapes[1].u) / 2 - (tx0 + tx1 - 1) / 2
    return out


@pytest.mark.parametrize("tid,seed", ALIGNED_CASES)
def test_at_the_pregrasp_pose_the_drawn_marker_meets_the_box_in_the_pixels(tid, seed):
    """The paper protocol's words, checked in the frame the policy gets, by colour alone: the
    release's 31x11 px red bar ends in the column just left of the blue box's left side and
    its centre is level with the box's centre; in the top view the 21x21 px red square is on
    the box's centre column. The tape under it is not seen."""
    task = make_task(tid)
    try:
        obs = _at_pregrasp(task, seed)
        side = obs.images["side"]
        bx0, by0, bx1, by1 = largest_blob(side, "blue", min_area=60).bbox
        bar = largest_blob(side, "red", min_area=3)
        assert (bar.bbox[2] - bar.bbox[0], bar.bbox[3] - bar.bbox[1]) == (31, 11)
        assert len(blobs(side, "red", min_area=3)) == 1  # no tape beside it
        assert bx0 - bar.bbox[2] == 0  # bbox ends one past the bar: the bar's last column is bx0 - 1
        assert abs(bar.v - (by0 + by1 - 1) / 2) <= 1.0
        if "top" in obs.images:
            tx0, _, tx1, _ = largest_blob(obs.images["top"], "blue", min_area=60).bbox
            square = largest_blob(obs.images["top"], "red", min_area=3)
            assert square.bbox[2] - square.bbox[0] == 21
            assert abs(square.u - (tx0 + tx1 - 1) / 2) <= 1.0
        np.testing.assert_allclose(task.alignment_error_px(), 0.0, atol=0.5)
        # in the world: the fingertips in front of the bottle, level with it, centred on it
        front = task._bottle_start[0] - G.BOTTLE_RADIUS
        tip = task.world.ee_pos()[0] + task._tape_front_offset[0]
        assert 0.025 < front - tip < 0.035  # the bar reaches 15 px past the tape's centre
        assert abs(task._pregrasp[2] - task._bottle_start[2]) < 0.012
        assert abs(task._pregrasp[1] - task._bottle_start[1]) < 0.002
    finally:
        task.close()


@pytest.mark.parametrize("tid,seed", ALIGNED_CASES)
def test_at_the_pregrasp_pose_the_tape_meets_the_box_in_the_pixels(tid, seed):
    """The -tape variants' words, checked in the rendered frames: side view, the red tape's
    front end touches the near (left) side of the blue box and its centre is level with the
    box's centre; top view, the midpoint of the two tapes is at the box's centre column."""
    task = make_task(f"{tid}-tape")
    tid = task.id.removesuffix("-tape")
    try:
        obs = _at_pregrasp(task, seed)
        px = _pixel_alignment(task, obs)
        assert abs(px["side_gap_cols"]) <= 1, px
        assert abs(px["side_row_near_tape_px"]) <= 1.5, px
        # the whole red blob also holds a sliver of the far finger's tape, seen past the near
        # finger from above or below (the bottom and top boards): it shifts the centre ~2 px
        assert abs(px["side_row_px"]) <= 2.5, px
        assert px["side_seen_area_ratio"] > 0.9, px  # the outline does not cut the tape
        if tid == "grasp-3d":
            assert abs(px["top_col_px"]) <= 1.0, px
        # the geometric residual the task solved for, and the boxes the policy sees
        np.testing.assert_allclose(task.alignment_error_px(), 0.0, atol=0.5)
        boxes = task.bottle_boxes()  # measured with the robot hidden: nothing in front of them
        for cam in task.cameras:
            assert task.last_boxes[cam] == [boxes[cam].to_dict()]
        # what the words promise in the world: fingertips just in front of the bottle, level
        # with it and centred on it
        front = task._bottle_start[0] - G.BOTTLE_RADIUS
        tip = task.world.ee_pos()[0] + task._tape_front_offset[0]
        assert 0.005 < front - tip < 0.02
        assert abs(task._pregrasp[2] - task._bottle_start[2]) < 0.012
        assert abs(task._pregrasp[1] - task._bottle_start[1]) < 0.002
    finally:
        task.close()


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_half_a_final_step_off_the_pregrasp_on_one_axis_still_grasps(task3d, axis, sign):
    offset = np.zeros(3)
    offset[axis] = sign * G.GraspThreeD.protocol.last_step / 2
    metrics, events = _grasp_from(task3d, 2, offset)
    assert metrics["success"] == 1.0, events


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 1, 0])  # grasp-2d: bottom, middle, top board
def test_half_a_final_step_off_on_every_board(seed):
    task = make_task("grasp-2d")
    try:
        for axis in range(3):
            for sign in (-1.0, 1.0):
                offset = np.zeros(3)
                offset[axis] = sign * task.protocol.last_step / 2
                metrics, events = _grasp_from(task, seed, offset)
                assert metrics["success"] == 1.0, (axis, sign, events)
    finally:
        task.close()


def test_the_hand_at_the_pregrasp_depth_passes_the_boards():
    """grasp-1d moves only up and down at the pre-grasp depth: the fingertips stay in front of
    the shelf's boards, so the hand can pass from one level to another."""
    task = make_task("grasp-1d")
    try:
        task.reset(0)
        w = task.world
        top = task._pregrasp.copy()
        top[2] = G.WORKSPACE[1][2] - 0.01
        w.teleport_ee([G.IK_SEED_X, top[1], top[2]], G.HORIZONTAL)
        w.teleport_ee(top, G.HORIZONTAL)
        w.settle()
        contacts = set()
        while w.ee_pos()[2] > G.WORKSPACE[0][2] + 0.04:
            contacts.update(w.move_ee([0.0, 0.0, -0.04]).contacts)
        assert not any("shelf" in c for c in contacts), contacts
    finally:
        task.close()
