"""Target Reach: actions move the cube the documented way, metrics on known states (the
paper's geometry, whose 3 cm offset costs coverage, and the wide goal), the Gymnasium
contract, and the reference controller solving it."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import recovlm.tasks.gym_env  # noqa: F401  (registers the envs)
from recovlm.eval.runner import episode_seeds, run_episode
from recovlm.policies.reference import ReferencePolicy
from recovlm.tasks import make_task
from recovlm.tasks.target_reach import CUBE_HALF, GOAL_HALF, RELEASE_BOX_PX, coverage


@pytest.fixture(scope="module")
def task():
    t = make_task("target-reach")
    yield t
    t.close()


@pytest.fixture(scope="module")
def wide():
    t = make_task("target-reach-wide")
    yield t
    t.close()


def _hold_off_goal(task, dx: float, dy: float) -> dict:
    task._hold_at(task.goal_xy() + np.array([dx, dy]))
    return task.metrics()


def test_paper_geometry_a_3cm_offset_costs_coverage(task):
    """The paper's box is drawn around the cube as seen at the goal: on it, full coverage and
    0 px; 3 cm off along either table axis, under 40% of the cube is in the box (the wide
    goal still covers fully there), as the paper's 31% at 34 px says."""
    task.reset(0)
    at = _hold_off_goal(task, 0.0, 0.0)
    assert at["coverage"] == pytest.approx(1.0) and at["pixel_distance"] == pytest.approx(0.0)
    for dx, dy in ((0.03, 0.0), (-0.03, 0.0), (0.0, 0.03), (0.0, -0.03)):
        m = _hold_off_goal(task, dx, dy)
        assert m["coverage"] < 0.4, (dx, dy, m)
        assert 20 < m["pixel_distance"] < 40, (dx, dy, m)
        assert m["distance_m"] == pytest.approx(0.03, abs=1e-3)
    near = _hold_off_goal(task, 0.01, 0.0)
    far = _hold_off_goal(task, 0.02, 0.0)
    assert 1.0 > near["coverage"] > far["coverage"] > 0.4
    assert far["pixel_distance"] == pytest.approx(2 * near["pixel_distance"], rel=0.2)


def test_paper_pixel_distance_is_in_the_release_frames_pixels(task):
    """The view's own pixels, scaled so the goal box is the release's 52 px wide."""
    task.reset(1)
    x0, _, x1, _ = task.goal_box_px()
    m = _hold_off_goal(task, 0.02, 0.0)
    assert m["pixel_distance"] == pytest.approx(m["pixel_distance_view"] * RELEASE_BOX_PX
                                                / (x1 - x0))
    assert 20 < x1 - x0 < 45  # the cube is about 24 px wide in the top view


def test_paper_goal_is_drawn_over_the_cube(task):
    """The box and the red square are drawn on the frame (nothing is on the table), over the
    cube when it is at the goal, as the release draws them."""
    from recovlm.perception.color import mask

    task.reset(2)
    task._hold_at(task.goal_xy())
    image = task.observe().images["top"]
    raw = task.world.render("top")
    x0, y0, x1, y1 = task.goal_box_px()
    assert mask(raw, "green").sum() == 0 and mask(raw, "red").sum() == 0
    green = mask(image, "green")
    assert green[y0, x0:x1].all() and green[y0:y1, x0].all()
    mx0, my0, mx1, my1 = task.marker_box_px()
    assert mask(image, "red")[my0:my1, mx0:mx1].all()
    assert (mx1 - mx0) == pytest.approx((x1 - x0) / 2, abs=2)
    assert mask(image, "blue")[y0:y1, x0:x1].sum() > 30  # the cube seen around the square


def test_coverage_on_hand_built_states():
    goal = (0.5, 0.0)
    assert coverage(goal, 0.0, goal) == pytest.approx(1.0)
    assert coverage((0.5 + GOAL_HALF + CUBE_HALF + 0.01, 0.0), 0.0, goal) == 0.0
    # cube centre on the goal's edge: half of it inside
    assert coverage((0.5 + GOAL_HALF, 0.0), 0.0, goal) == pytest.approx(0.5)
    # rotated by 45 degrees and centred: still wholly inside
    assert coverage(goal, np.pi / 4, goal) == pytest.approx(1.0)


@pytest.mark.parametrize("action, axis, sign", [("up", 1, 1), ("down", 1, -1), ("forward", 0, 1),
                                                ("backward", 0, -1)])
def test_actions_move_the_cube_the_documented_way(task, action, axis, sign):
    task.reset(11)
    before = task.world.body_pos("cube")
    img_before = task.world.project("top", before)
    out = task.step(action)
    after = task.world.body_pos("cube")
    moved = after - before
    # the protocol's step, to 1 mm (achieved errors are below 0.1 mm)
    assert moved[axis] == pytest.approx(sign * 0.04, abs=1e-3)
    assert abs(moved[1 - axis]) < 1e-3 and abs(moved[2]) < 1e-3
    # and in the image, the way the action's name says
    du, dv = task.world.project("top", after) - img_before
    expected = task.effects[action].image_dirs["top"]
    assert np.dot([du, dv], expected) > 0.8 * np.hypot(du, dv)
    assert out.step_size == pytest.approx(0.04)


def test_step_size_shrinks_and_episode_ends(task):
    task.reset(5)
    sizes = []
    while not task.done:
        sizes.append(task.step("forward" if task.step_index % 2 == 0 else "backward").step_size)
    assert len(sizes) == 20
    assert sizes[-1] == pytest.approx(0.04 * 0.98**19)
    with pytest.raises(RuntimeError, match="episode is over"):
        task.step("up")


def test_unknown_action_is_rejected(task):
    task.reset(1)
    with pytest.raises(ValueError, match="unknown action 'left'"):
        task.step("left")


def test_metrics_at_known_state(task):
    task.reset(2)
    goal = task.goal_xy()
    cube = task.world.body_pos("cube")
    task.world.move_ee([goal[0] - cube[0], goal[1] - cube[1], 0.0])
    m = task.metrics()
    assert m["coverage"] > 0.99
    assert m["pixel_distance"] < 6.0


def _px_per_m(task, axis: int) -> float:
    """The top view's scale along a table axis at the goal, from the goal square's two edges."""
    goal = np.array([*task.goal_xy(), 0.0])
    edge = np.zeros(3)
    edge[axis] = GOAL_HALF
    w = task.world
    return float(np.linalg.norm(w.project("top", goal + edge) - w.project("top", goal - edge)) / (2 * GOAL_HALF))


@pytest.mark.parametrize("axis", [0, 1])
def test_pixel_distance_on_hand_built_states(wide, axis):
    """The wide goal: a cube placed 5 cm off the goal along one axis is the view's scale x
    5 cm away in pixels; half-way there, half as far."""
    task = wide
    task.reset(2)
    goal = task.goal_xy()
    scale = _px_per_m(task, axis)
    assert 400 < scale < 900  # the docstring's "about 6 px/cm"
    seen = {}
    for off in (0.05, 0.025, -0.05):
        target = goal.copy()
        target[axis] += off
        cube = task.world.body_pos("cube")
        task.world.move_ee([target[0] - cube[0], target[1] - cube[1], 0.0])
        m = task.metrics()
        assert m["distance_m"] == pytest.approx(abs(off), abs=1e-3)
        assert m["pixel_distance"] == pytest.approx(scale * abs(off), rel=0.12)
        assert m["coverage"] == pytest.approx(1.0 - max(0.0, abs(off) + CUBE_HALF - GOAL_HALF) / (2 * CUBE_HALF), abs=0.03)
        seen[off] = m["pixel_distance"]
    assert seen[0.025] == pytest.approx(seen[0.05] / 2, rel=0.1)


def test_seeded_start_is_reproducible_and_away_from_goal():
    a, b = make_task("target-reach"), make_task("target-reach")
    try:
        a.reset(42)
        b.reset(42)
        assert a.scenario == b.scenario
        assert 0.09 < a.metrics()["distance_m"] < 0.23
        a.reset(43)
        assert a.scenario != b.scenario
    finally:
        a.close()
        b.close()


def test_gymnasium_env_checker_passes():
    env = gym.make("recovlm/TargetReach-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs["top"].shape == (480, 640, 3)
    _, reward, terminated, truncated, info = env.step(env.unwrapped.action_names.index("stop"))
    assert terminated and not truncated
    env.close()


def test_reference_controller_reaches_the_goal(task, wide):
    """Past the ceiling's guarantee (its worst case) on the paper's goal; full on the wide."""
    policy = ReferencePolicy()
    results = [run_episode(task, policy, s)["metrics"]["coverage"] for s in episode_seeds(0, 5)]
    assert np.mean(results) >= task.ceiling["coverage"]
    assert min(results) > 0.3
    results = [run_episode(wide, policy, s)["metrics"]["coverage"] for s in episode_seeds(0, 3)]
    assert np.mean(results) >= 0.9


def test_reference_controller_never_reads_state(task, monkeypatch):
    """It must work from images alone: hide the simulator from it and it still acts."""
    policy = ReferencePolicy()
    obs = task.reset(4)
    policy.reset(task, 4)
    monkeypatch.setattr(task, "world", None)
    decision = policy.act(obs)
    assert decision.action in task.protocol.actions


def test_moves_stop_at_the_workspace_limit(task):
    task.reset(0)
    lo, hi = task.workspace
    events = []
    for _ in range(12):
        events += task.step("up").events
    y = task.world.ee_pos()[1]
    assert y <= hi[1] + 1e-3
    assert "move cut at the workspace limit" in events


def test_without_key_visual_elements_the_goal_stays():
    """The red square and the tape go; the green goal is the task itself and stays."""
    from recovlm.perception.color import mask

    bare = make_task("target-reach", key_visual_elements=False)
    try:
        image = bare.reset(3).images["top"]
        assert bare.enabled_elements == ("goal_area",)
        assert mask(image, "green").sum() > 200  # the box's 3 px outline
        assert mask(image, "red").sum() == 0
    finally:
        bare.close()
