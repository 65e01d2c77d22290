"""rotation-wrist: recovlm's wrist rotation (the paper's base rotation: test_base_rotation.py)."""

import numpy as np
import pytest

from recovlm.perception.color import mask
from recovlm.sim.world import down_orientation
from recovlm.tasks.registry import make_task
from recovlm.tasks.rotation import RotationWrist as Rotation, angle_between_axes_deg


@pytest.fixture(scope="module")
def task():
    t = make_task("rotation-wrist")
    yield t
    t.close()


def test_protocol_is_the_papers():
    p = Rotation.protocol
    assert p.actions == ("rotate-left", "rotate-right")
    assert (p.max_steps, p.step_size, p.step_unit, p.shrink) == (10, 5.0, "deg", 0.98)
    assert Rotation.ceiling["final_angle_error_deg"] == pytest.approx(0.5 * 5 * 0.98**9, abs=0.01)


def test_start_offset_in_range(task):
    for seed in range(5):
        task.reset(seed)
        assert 15.0 <= task.metrics()["final_angle_error_deg"] <= 35.0
        assert 15.0 <= abs(task.scenario["start_offset_deg"]) <= 35.0


@pytest.mark.parametrize("action,sign", [("rotate-left", 1.0), ("rotate-right", -1.0)])
def test_actions_turn_the_right_way_by_the_step(task, action, sign):
    task.reset(3)
    for expected in (5.0, 4.9):
        yaw0 = task.world.ee_yaw()
        out = task.step(action)
        turned = np.rad2deg(np.angle(np.exp(1j * (task.world.ee_yaw() - yaw0))))
        assert turned == pytest.approx(sign * expected, abs=0.1)
        assert out.step_size == pytest.approx(expected)


def test_metric_on_hand_built_states(task):
    task.reset(0)
    yaw = task.block_yaw()
    w = task.world
    for offset, expected in ((0.0, 0.0), (20.0, 20.0), (-12.0, 12.0), (170.0, 10.0), (90.0, 90.0)):
        w.teleport_ee(w.ee_pos(), down_orientation(yaw + np.deg2rad(offset)))
        assert task.metrics()["final_angle_error_deg"] == pytest.approx(expected, abs=0.05)
    assert angle_between_axes_deg(0.0, np.pi) == pytest.approx(0.0)


def test_stop_ends_the_episode(task):
    task.reset(1)
    task.step("stop")
    assert task.done
    with pytest.raises(RuntimeError):
        task.step("rotate-left")


def test_detector_box_is_a_switchable_overlay():
    t = make_task("rotation-wrist", key_visual_elements=("gripper_tape",))
    try:
        plain = t.reset(0).images["top"]
        assert mask(plain, "blue").sum() == 0 and t.last_boxes == {}
        t.set_visual_elements(True)
        boxed = t.observe().images["top"]
        assert mask(boxed, "blue").sum() > 200
        (box,) = t.last_boxes["top"]
        assert box["source"] == "oracle" and box["label"] == "yellow block"
        assert t.scenario["detector"] == "oracle"
    finally:
        t.close()



@pytest.mark.slow
def test_reference_controller_meets_the_threshold(task, reference_runner):
    episodes = reference_runner(task, 10)
    errors = [ep["metrics"]["final_angle_error_deg"] for ep in episodes]
    assert np.mean(errors) <= 3.0, errors
    assert all(ep["best"]["final_angle_error_deg"]["value"] <= e + 1e-9 for ep, e in zip(episodes, errors))


def test_start_offset_is_relative_to_the_block(task):
    """The contract: the target at a yaw offset of 15 to 35 degrees to either side of the gripper."""
    from recovlm.tasks.rotation import BLOCK_YAW_DEG, START_OFFSET_DEG

    signs = set()
    for seed in range(12):
        task.reset(seed)
        offset = task.scenario["start_offset_deg"]
        assert START_OFFSET_DEG[0] <= abs(offset) <= START_OFFSET_DEG[1]
        assert abs(task.scenario["block_yaw_deg"]) <= BLOCK_YAW_DEG
        relative = np.rad2deg(np.angle(np.exp(1j * (task.world.ee_yaw() - task.block_yaw()))))
        assert relative == pytest.approx(offset, abs=0.2)  # relative to the block, not absolute
        signs.add(np.sign(offset))
    assert signs == {-1.0, 1.0}


def test_docstring_states_the_code():
    import mujoco

    from recovlm.tasks import rotation as R

    doc = " ".join(R.__doc__.split())
    assert f"yaw (-{R.BLOCK_YAW_DEG:.0f} to {R.BLOCK_YAW_DEG:.0f} degrees)" in doc
    assert f"by {R.START_OFFSET_DEG[0]:.0f} to {R.START_OFFSET_DEG[1]:.0f} degrees to a random side" in doc
    assert f"fingertips about {R.FINGERTIP_GAP * 100:.0f} cm above" in doc
    # and the gap is what the scene has: the lowest finger box above the block's top face
    t = make_task("rotation-wrist")
    try:
        t.reset(0)
        m, d = t.world.model, t.world.data
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        low = min(float(((corners * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])[:, 2].min())
                  for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith("gripper/")
                  and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX)
        assert low - 2 * R.BLOCK_HALF[2] == pytest.approx(R.FINGERTIP_GAP, abs=0.005)
    finally:
        t.close()
