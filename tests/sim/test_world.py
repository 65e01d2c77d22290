"""The simulated world: builds, renders deterministically, and moves the arm as asked."""

import numpy as np
import pytest

import recovlm  # noqa: F401  (chooses the GL backend before mujoco loads)
from recovlm.sim.scene import CameraSpec, add_camera, base_scene
from recovlm.sim.world import World, down_orientation
from recovlm.tasks import make_task


@pytest.fixture(scope="module")
def world():
    spec = base_scene()
    add_camera(spec, CameraSpec("front", (1.4, 0.0, 0.6), (0.4, 0.0, 0.1)))
    w = World(spec)
    yield w
    w.close()


def test_scene_renders_identical_frames_twice():
    frames = []
    for _ in range(2):
        task = make_task("target-reach")
        obs = task.reset(7)
        frames.append(obs.images["top"])
        task.close()
    assert frames[0].shape == (480, 640, 3) and frames[0].dtype == np.uint8
    assert frames[0].std() > 5  # not a blank image
    assert np.array_equal(frames[0], frames[1])


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_cartesian_move_is_accurate(world, axis, sign):
    world.reset()
    world.teleport_ee([0.5, 0.0, 0.15], down_orientation())
    world.settle()
    start = world.ee_pos()
    delta = np.zeros(3)
    delta[axis] = 0.04 * sign
    result = world.move_ee(delta)
    moved = world.ee_pos() - start
    assert np.linalg.norm(moved - delta) < 1e-3
    assert np.sign(moved[axis]) == sign
    assert abs(result.achieved[axis] - delta[axis]) < 1e-3


def test_yaw_move_turns_the_gripper(world):
    world.reset()
    world.teleport_ee([0.5, 0.0, 0.15], down_orientation(0.0))
    world.settle()
    yaw0 = world.ee_yaw()
    world.move_ee(np.zeros(3), np.deg2rad(5.0))
    assert np.rad2deg(world.ee_yaw() - yaw0) == pytest.approx(5.0, abs=0.3)


def test_projection_matches_rendered_marker():
    task = make_task("target-reach")
    obs = task.reset(3)
    goal = task.goal_xy()
    u, v = task.world.project("top", [goal[0], goal[1], 0.0])
    pixel = obs.images["top"][int(round(v)), int(round(u))]
    assert pixel[0] > 150 and pixel[1] < 80 and pixel[2] < 80  # the red centre marker
    task.close()


def test_missing_assets_error_names_the_fix(tmp_path, monkeypatch):
    from recovlm.assets import AssetsMissingError, require_assets

    monkeypatch.setenv("RECOVLM_ASSETS", str(tmp_path / "nothing"))
    with pytest.raises(AssetsMissingError, match="recovlm fetch-assets"):
        require_assets()


def test_extract_from_wheel(tmp_path):
    import zipfile

    from recovlm.assets import extract_from_wheel

    wheel = tmp_path / "robosuite-1.5.2-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as zf:
        zf.writestr("robosuite/models/assets/robots/kinova3/robot.xml", "<mujoco/>")
        zf.writestr("robosuite/models/assets/robots/kinova3/meshes/a.stl", "x")
        zf.writestr("robosuite/models/assets/grippers/robotiq_gripper_85.xml", "<mujoco/>")
        zf.writestr("robosuite/models/assets/robots/panda/robot.xml", "<mujoco/>")
    dest = tmp_path / "assets"
    extract_from_wheel(wheel, dest)
    assert (dest / "robots/kinova3/robot.xml").exists()
    assert (dest / "robots/kinova3/meshes/a.stl").exists()
    assert not (dest / "robots/panda").exists()
    assert (dest / ".complete").exists()


def _mujoco_geom_ids(world: World, camera: str) -> np.ndarray:
    """MuJoCo's own segmentation of the same scene, as a geom id per pixel (-1: none)."""
    import mujoco

    r = mujoco.Renderer(world.model, world.height, world.width)
    try:
        r.update_scene(world.data, camera=camera, scene_option=world._scene_option)
        r.enable_segmentation_rendering()
        seg = r.render()
    finally:
        r.close()
    return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)


@pytest.mark.parametrize("task_id,variation", [("grasp-3d", "clean"), ("rotation", "clean"),
                                               ("lego-assembly", "clean"), ("grasp-2d", "hard")])
def test_geom_ids_are_mujocos_segmentation(task_id, variation):
    """The lookup read-out gives MuJoCo's own segmentation pixel for pixel: from every
    camera, at the start and after a move, with the robot hidden too, and on a varied scene
    (its textured surfaces left out of both)."""
    task = make_task(task_id, variation=variation)
    try:
        task.reset(3)
        w = task.world
        for moved in (False, True):
            if moved:
                task.step(task.protocol.actions[0])
            for cam in task.cameras:
                ids = w.render_geom_ids(cam)
                assert ids.shape == (w.height, w.width) and ids.dtype == np.int32
                skip, saved = w.segmentation_skip, w.model.geom_group.copy()
                w.model.geom_group[skip] = 3
                try:
                    want = _mujoco_geom_ids(w, cam)
                finally:
                    w.model.geom_group[:] = saved
                assert np.array_equal(ids, want)
                assert len(np.unique(ids)) > 3  # a real picture: background and several geoms
                with w.hidden_geom_groups(1):  # the robot's visuals
                    hidden = w.render_geom_ids(cam)
                    w.model.geom_group[skip] = 3
                    try:
                        assert np.array_equal(hidden, _mujoco_geom_ids(w, cam))
                    finally:
                        w.model.geom_group[:] = saved
                assert not np.array_equal(hidden, ids)  # the arm was in the picture
    finally:
        task.close()
