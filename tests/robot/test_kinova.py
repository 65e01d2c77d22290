"""The Kinova Gen3 driver against a fake of the Kortex API and pyrealsense2 (no hardware here).

Pinned: the calls and their arguments (relative ReachPose from the feedback pose with a speed
limit, joint-0 rotation as the release, Home action, gripper), the failure modes (abort, no
notification, refused action, refused session, missing camera, no frame, missing vendor
package), the stop from another thread, and the whole loop: reference policy -> robot server
-> this driver -> fake arm, with the cube reaching the goal.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from recovlm.robot.base import Move, RobotError
from recovlm.robot.kinova import KinovaConfig, KinovaRobot
from tests.robot import fake_vendor
from tests.robot.fake_vendor import FakeArm

SERIAL = "851112062064"


@pytest.fixture
def arm(monkeypatch):
    a = FakeArm()
    fake_vendor.install(monkeypatch, a)
    return a


def _config(**kw) -> KinovaConfig:
    base = {"cameras": {"top": {"serial": SERIAL, "frames_per_read": 2}},
            "gripper_settle_s": 0.0, "action_timeout_s": 2.0,
            "visual_elements": ["goal_area", "target_marker"]}
    return KinovaConfig.model_validate({**base, **kw})


def _actions(arm):
    return [c[1] for c in arm.calls if c[0] == "ExecuteAction"]


def test_relative_move_is_a_reach_pose_from_the_feedback_pose(arm):
    robot = KinovaRobot(_config(speed_mps=0.04))
    try:
        assert ("SetServoingMode", fake_vendor.SINGLE_LEVEL_SERVOING) in arm.calls
        x0, y0, z0 = arm.pose[:3]
        out = robot.apply(Move(kind="move", translation_m=(0.03, -0.01, 0.0)))
        action = _actions(arm)[-1]
        t = action.reach_pose.target_pose
        assert (t.x, t.y, t.z) == pytest.approx((x0 + 0.03, y0 - 0.01, z0))
        assert (t.theta_x, t.theta_y, t.theta_z) == (180.0, 0.0, 90.0)  # orientation kept
        assert action.reach_pose.constraint.speed.translation == 0.04
        assert out.achieved[:3] == pytest.approx([0.03, -0.01, 0.0])
        assert out.metrics == {} and not out.done
        assert arm.subscribers == {}  # every notification handle unsubscribed
    finally:
        robot.close()
    assert not arm.connected and not arm.session


def test_rotation_turns_joint_0_as_the_release(arm):
    robot = KinovaRobot(_config())
    try:
        j0 = arm.joints[0]
        out = robot.apply(Move(kind="move", yaw_deg=5.0))
        angles = [a.value for a in _actions(arm)[-1].reach_joint_angles.joint_angles.joint_angles]
        assert angles[0] == j0 + 5.0 and angles[1:] == FakeArm.HOME[1:]
        assert out.achieved[3] == pytest.approx(np.deg2rad(5.0))
    finally:
        robot.close()


def test_episode_start_homes_opens_and_the_last_step_grasps_and_lifts(arm):
    robot = KinovaRobot(_config())
    try:
        robot.start_episode(7, ["goal_area", "target_marker"],
                            {"close_gripper": True, "lift_m": 0.1})
        assert ("ExecuteActionFromReference", "h-home") in arm.calls
        assert arm.gripper == 0.0
        z0 = arm.pose[2]
        out = robot.apply(Move(kind="hold", final=True))
        assert out.done and out.events == ["gripper closed", "lifted 10.0 cm"]
        assert arm.gripper == 1.0 and arm.pose[2] == pytest.approx(z0 + 0.1)
        with pytest.raises(RobotError, match="the scene has key visual elements"):
            robot.start_episode(8, ["gripper_tape"])
    finally:
        robot.close()


@pytest.mark.parametrize("fault, message", [
    ("abort", "the arm aborted the relative move"),
    ("silent", "no end of the action within 0.3 s; the arm was stopped"),
    ("refuse", "the arm refused the relative move: Server error name=INVALID_PARAM"),
])
def test_action_failures_are_errors_that_name_them(arm, fault, message):
    robot = KinovaRobot(_config(action_timeout_s=0.3))
    try:
        arm.fail_next = fault
        before = list(arm.pose)
        with pytest.raises(RobotError, match=message):
            robot.apply(Move(kind="move", translation_m=(0.02, 0, 0)))
        assert arm.pose == before and arm.subscribers == {}
        if fault == "silent":
            assert ("Stop", None) in arm.calls
    finally:
        robot.close()


def test_halt_from_another_thread_stops_a_move(arm):
    arm.TIME_SCALE = 5.0  # a slow move: 2 cm at 5 cm/s takes 2 s
    robot = KinovaRobot(_config(action_timeout_s=10))
    try:
        threading.Timer(0.2, robot.halt).start()
        t0 = time.monotonic()
        with pytest.raises(RobotError, match="stopped"):
            robot.apply(Move(kind="move", translation_m=(0.02, 0, 0)))
        assert time.monotonic() - t0 < 1.5 and arm.stops == 1
        with pytest.raises(RobotError, match="the arm was stopped"):
            robot.apply(Move(kind="move", translation_m=(0.02, 0, 0)))
    finally:
        robot.close()


def test_connection_and_camera_failures(arm, monkeypatch):
    arm.fail_connect = True
    with pytest.raises(RobotError, match="cannot reach the Kinova arm at 192.168.1.10:10000"):
        KinovaRobot(_config())
    arm.fail_connect = False
    monkeypatch.setenv("KINOVA_PASSWORD", "wrong-secret")
    with pytest.raises(RobotError, match="refused a session for user 'admin'") as err:
        KinovaRobot(_config())
    assert "wrong-secret" not in str(err.value)
    monkeypatch.delenv("KINOVA_PASSWORD")
    with pytest.raises(RobotError, match="camera 'top' \\(RealSense serial 123\\) did not start"):
        KinovaRobot(_config(cameras={"top": {"serial": "123"}}))
    robot = KinovaRobot(_config())
    try:
        image = robot.observe()["top"]
        assert image.shape == (480, 640, 3) and image.dtype == np.uint8
        u, v = 320 + int((arm.pose[0] - 0.5) * 600), 240 - int(arm.pose[1] * 600)
        assert tuple(image[v, u]) == (0, 40, 200)  # BGR from the camera, RGB out: blue cube
        arm.camera_fault = "no_frames"
        with pytest.raises(RobotError, match="sent no frame: Frame didn't arrive within 5000"):
            robot.observe()
    finally:
        robot.close()


def test_missing_vendor_packages_are_one_line_errors(monkeypatch):
    for name in [m for m in sys.modules if m.startswith("kortex_api")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "kortex_api", None)  # import fails
    with pytest.raises(RobotError, match="needs the Kortex API \\(kortex_api\\): install "
                                         "Kinova's kortex_api wheel"):
        KinovaRobot(_config())
    from recovlm.robot.realsense import RealSenseCamera, CameraConfig
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(RobotError, match="pip install 'recovlm\\[kinova\\]'"):
        RealSenseCamera("top", CameraConfig(serial=SERIAL))


def test_config_file_refuses_a_password(tmp_path):
    path = tmp_path / "arm.yaml"
    path.write_text("ip: 10.0.0.2\npassword: hunter2\ncameras: {top: {serial: '1'}}\n")
    with pytest.raises(ValueError, match="do not keep the arm's password in a file"):
        KinovaConfig.from_yaml(path)
    path.write_text("ip: 10.0.0.2\ncameras: {}\n")
    with pytest.raises(ValueError, match="cameras"):
        KinovaConfig.from_yaml(path)


def test_reference_policy_reaches_the_goal_through_server_and_driver(arm, tmp_path):
    """The whole stack: run_episodes -> RobotEpisode -> HTTP -> RobotServer -> KinovaRobot ->
    fake Kortex API and fake RealSense; the reference perception reads the fake camera."""
    from recovlm.eval.motion_kind import run_episodes
    from recovlm.policies.factory import make_policy
    from recovlm.robot.client import RobotClient, RobotEpisode
    from recovlm.robot.server import Limits, RobotServer
    from recovlm.spec import spec_of
    from recovlm.tasks.registry import get_task_class

    arm.pose = [0.42, -0.08, 0.20, 180.0, 0.0, 90.0]
    robot = KinovaRobot(_config(home_joints_deg=None))
    box = ((0.30, -0.30, 0.05), (0.75, 0.30, 0.40))
    with RobotServer(robot, limits=Limits(workspace=box)) as server:
        spec = spec_of(get_task_class("target-reach-wide"))  # a physical goal on the table
        env = RobotEpisode(spec, RobotClient(server.url))
        meta = {"task": "target-reach-wide", "policy": "reference", "strategy": None,
                "model": None}
        summary = run_episodes(env, make_policy("reference"), 1, 0, tmp_path, meta,
                               save_frames=True)
        env.close()
    assert summary["episodes"] == 1
    # no simulator measures it: the metric comes from the camera image, and the log says so
    import json
    ep = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    assert ep["scenario"]["metrics_source"] == "images"
    off_px = 600 * np.hypot(arm.pose[0] - arm.goal[0], arm.pose[1] - arm.goal[1])
    assert ep["metrics"]["coverage"] == 1.0
    assert abs(ep["metrics"]["pixel_distance"] - off_px) < 2  # the camera's 600 px/m
    assert ep["start_metrics"]["coverage"] == 0.0
    assert np.hypot(arm.pose[0] - arm.goal[0], arm.pose[1] - arm.goal[1]) < 0.02
    assert (tmp_path / "frames" / "ep000" / "step00_top.jpg").is_file()


def test_a_real_robot_server_needs_a_workspace(arm):
    from recovlm.robot.server import RobotServer

    robot = KinovaRobot(_config())
    try:
        with pytest.raises(RobotError, match="a real robot needs a workspace box"):
            RobotServer(robot)
    finally:
        robot.close()


def test_the_shipped_examples_load():
    from pathlib import Path

    from recovlm.spec import load_spec

    root = Path(__file__).resolve().parents[2] / "examples"
    spec = load_spec(root / "table-push.yaml")
    assert spec.perception == "target-reach" and spec.cameras == ("top",)
    config = KinovaConfig.from_yaml(root / "kinova-gen3.yaml")
    assert set(config.cameras) == {"top", "side"} and config.rotate_joint == 0


def test_post_stop_reaches_the_arm_while_a_step_runs(arm):
    """The server's /stop does not wait for the move in flight: it calls Base.Stop() and the
    step in flight ends with an error saying so; later moves are refused."""
    from recovlm.robot.client import RobotClient
    from recovlm.robot.server import Limits, RobotServer

    arm.TIME_SCALE = 5.0  # 3 cm at 5 cm/s: 3 s
    robot = KinovaRobot(_config(action_timeout_s=10))
    box = ((0.0, -0.5, 0.0), (0.9, 0.5, 0.6))
    with RobotServer(robot, limits=Limits(workspace=box)) as server:
        client = RobotClient(server.url)
        ep = client.start_episode(0, None)
        errors = []

        def step():
            try:
                client.step(ep.episode_id, 0, Move(kind="move", translation_m=(0.03, 0, 0)))
            except RobotError as err:
                errors.append(str(err))

        t = threading.Thread(target=step)
        t0 = time.monotonic()
        t.start()
        time.sleep(0.3)
        RobotClient(server.url).stop()
        t.join(timeout=5)
        assert time.monotonic() - t0 < 2.0 and arm.stops >= 1
        assert errors and "relative move stopped (POST /stop)" in errors[0]
        with pytest.raises(RobotError, match="stopped"):
            client.step(ep.episode_id, 0, Move(kind="move", translation_m=(0.01, 0, 0)))
        client.close()
