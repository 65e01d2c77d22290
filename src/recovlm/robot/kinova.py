"""A Kinova Gen3 behind the :class:`~recovlm.robot.base.Robot` protocol, through the Kortex API
(extra ``[kinova]``; the ``kortex_api`` wheel comes from Kinova, not PyPI).

The moves are the paper's release's (``motion_level/table_top_push.py``):

- a relative Cartesian move is a ``ReachPose`` action whose target is the tool pose read from
  ``BaseCyclic.RefreshFeedback()`` plus the delta, orientation unchanged;
- a rotation adds the angle to one joint (the release turns joint 0, the base; the named
  option ``rotate_joint`` picks another, e.g. 6 for the wrist) with a ``ReachJointAngles``;
- each action is started with ``Base.ExecuteAction`` and waited for through
  ``OnNotificationActionTopic`` until ``ACTION_END`` or ``ACTION_ABORT``, at most
  ``action_timeout_s`` (the release's 20 s);
- home is a ``ReachJointAngles`` to the configured ready pose (the release's
  ``READY_POSITION``), or the arm's own "Home" action when none is configured.

Beyond the release: each Cartesian move carries a speed limit (``speed_mps``,
``CartesianSpeed``); a timed-out or aborted action is an error that names it, after
``Base.Stop()``; ``halt()`` (the server's ``POST /stop``) calls ``Base.Stop()`` at once, from
any thread; the gripper closes and the hand lifts after the last step where the task spec says
so (``finish``), through ``SendGripperCommand``.

This driver has NOT been run on a real arm here (no hardware): it is built against the Kortex
API's Python surface and tested against a fake of it (``tests/robot/fake_vendor.py``): the
calls, their arguments, and their failure modes (an abort, no notification, a server error).
"""

from __future__ import annotations

import importlib
import os
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, Field, ValidationError

from recovlm import plainyaml
from recovlm.robot.base import Applied, EpisodeInfo, Move, Pose, RobotError, RobotInfo
from recovlm.robot.realsense import CameraConfig, RealSenseCamera

INSTALL_HINT = ("install Kinova's kortex_api wheel (e.g. pip install "
                "kortex_api-2.6.0.post3-py3-none-any.whl from Kinova's artifactory; see "
                "docs/real-robot.md) and pip install 'recovlm[kinova]'")


def import_kortex() -> SimpleNamespace:
    """The Kortex API modules this driver uses, or a one-line error saying how to install."""
    names = {
        "TCPTransport": "kortex_api.TCPTransport",
        "RouterClient": "kortex_api.RouterClient",
        "SessionManager": "kortex_api.SessionManager",
        "BaseClientRpc": "kortex_api.autogen.client_stubs.BaseClientRpc",
        "BaseCyclicClientRpc": "kortex_api.autogen.client_stubs.BaseCyclicClientRpc",
        "Base_pb2": "kortex_api.autogen.messages.Base_pb2",
        "Session_pb2": "kortex_api.autogen.messages.Session_pb2",
    }
    try:
        mods = {k: importlib.import_module(v) for k, v in names.items()}
    except ImportError:
        raise RobotError(f"the Kinova driver needs the Kortex API (kortex_api): "
                         f"{INSTALL_HINT}") from None
    return SimpleNamespace(**mods)


class KinovaConfig(BaseModel):
    """A Kinova Gen3 setup (``recovlm robot-server --kinova CONFIG.yaml``). The password is
    read from the environment variable named by ``password_env``, never from the file."""

    ip: str = "192.168.1.10"
    port: int = 10000
    username: str = "admin"
    password_env: str = "KINOVA_PASSWORD"
    cameras: dict[str, CameraConfig] = Field(min_length=1)
    #: joint angles (degrees) of the ready pose; None: the arm's "Home" action
    home_joints_deg: list[float] | None = None
    rotate_joint: int = Field(0, ge=0)  # the release turns joint 0 (the base)
    speed_mps: float = Field(0.05, gt=0, le=0.5)
    rotation_speed_dps: float = Field(15.0, gt=0, le=90)
    action_timeout_s: float = Field(20.0, gt=0)
    gripper_closed: float = Field(1.0, ge=0, le=1)  # GRIPPER_POSITION value: 0 open, 1 closed
    gripper_settle_s: float = Field(1.5, ge=0)
    visual_elements: list[str] = Field(default_factory=list)

    @classmethod
    def from_yaml(cls, path: "str | Path") -> "KinovaConfig":
        try:
            data = plainyaml.load(Path(path).read_text()) or {}
        except OSError as err:
            raise ValueError(f"cannot read Kinova config {path}: {err.strerror or err}") from None
        except yaml.YAMLError as err:
            raise ValueError(f"{path}: not valid YAML: {err}") from None
        if "password" in data:
            raise ValueError(f"{path}: do not keep the arm's password in a file; set "
                             f"${data.get('password_env', 'KINOVA_PASSWORD')} instead")
        try:
            return cls.model_validate(data)
        except ValidationError as err:
            first = err.errors()[0]
            raise ValueError(f"{path}: {'.'.join(map(str, first['loc']))}: {first['msg']}") from None


class KinovaRobot:
    """See the module docstring. ``kortex`` and ``rs`` may be given (tests pass fakes);
    otherwise they are imported on construction, with an install hint if missing."""

    def __init__(self, config: KinovaConfig, kortex: Any | None = None, rs: Any | None = None,
                 connect: bool = True) -> None:
        self.config = config
        self.k = kortex if kortex is not None else import_kortex()
        self.cameras = {name: RealSenseCamera(name, cam, rs) for name, cam in config.cameras.items()}
        self._finish: dict[str, Any] = {}
        self._halted = threading.Event()
        self._transport = self._session = self.base = self.cyclic = None
        if connect:
            self.connect()

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        k, c = self.k, self.config
        transport = k.TCPTransport.TCPTransport()
        router = k.RouterClient.RouterClient(transport, k.RouterClient.RouterClient.basicErrorCallback)
        try:
            transport.connect(c.ip, c.port)
        except Exception as err:
            raise RobotError(f"cannot reach the Kinova arm at {c.ip}:{c.port}: {err}") from None
        self._transport = transport
        info = k.Session_pb2.CreateSessionInfo()
        info.username = c.username
        info.password = os.environ.get(c.password_env, "admin")
        info.session_inactivity_timeout = 60000  # ms
        info.connection_inactivity_timeout = 2000  # ms
        session = k.SessionManager.SessionManager(router)
        try:
            session.CreateSession(info)
        except Exception as err:  # the message must not carry the password: it does not
            transport.disconnect()
            raise RobotError(f"the Kinova arm at {c.ip} refused a session for user "
                             f"{c.username!r}: {type(err).__name__}") from None
        self._session = session
        self.base = k.BaseClientRpc.BaseClient(router)
        self.cyclic = k.BaseCyclicClientRpc.BaseCyclicClient(router)
        mode = k.Base_pb2.ServoingModeInformation()
        mode.servoing_mode = k.Base_pb2.SINGLE_LEVEL_SERVOING
        self.base.SetServoingMode(mode)
        for cam in self.cameras.values():
            cam.start()

    def close(self) -> None:
        for cam in self.cameras.values():
            cam.stop()
        if self._session is not None:
            try:
                self._session.CloseSession()
            finally:
                self._session = None
        if self._transport is not None:
            self._transport.disconnect()
            self._transport = None

    # ------------------------------------------------------------------ protocol
    def info(self) -> RobotInfo:
        return RobotInfo(name=f"kinova-gen3@{self.config.ip}", cameras=list(self.cameras),
                         simulated=False, visual_elements=list(self.config.visual_elements),
                         switchable_elements=False, max_translation_m=0.10, max_yaw_deg=30.0)

    def start_episode(self, seed: int, visual_elements: list[str] | None,
                      finish: dict[str, Any] | None = None) -> EpisodeInfo:
        if visual_elements is not None and set(visual_elements) != set(self.config.visual_elements):
            raise RobotError(f"the scene has key visual elements {self.config.visual_elements}; "
                             f"the task wants {visual_elements}")
        self._halted.clear()
        self._finish = dict(finish or {})
        self.home()
        self.set_gripper(0.0)
        return EpisodeInfo(episode_id="", scenario={"seed": seed, "scene": "set by the operator"},
                           visual_elements=list(self.config.visual_elements))

    def observe(self) -> dict[str, np.ndarray]:
        return {name: cam.read() for name, cam in self.cameras.items()}

    def tool_pose(self) -> Pose:
        fb = self._feedback()
        return Pose(xyz=(fb.base.tool_pose_x, fb.base.tool_pose_y, fb.base.tool_pose_z),
                    yaw_deg=fb.base.tool_pose_theta_z)

    def apply(self, move: Move) -> Applied:
        events: list[str] = []
        start = self._feedback().base
        if move.kind == "move":
            if self._halted.is_set():
                raise RobotError("the arm was stopped; start a new episode")
            if any(move.translation_m):
                self._reach_relative(move.translation_m)
            if move.yaw_deg:
                self._turn_joint(move.yaw_deg)
        end = self._feedback().base
        achieved = [end.tool_pose_x - start.tool_pose_x, end.tool_pose_y - start.tool_pose_y,
                    end.tool_pose_z - start.tool_pose_z,
                    float(np.deg2rad(_wrap_deg(end.tool_pose_theta_z - start.tool_pose_theta_z)))]
        done = move.kind == "stop" or move.final
        if done:
            events.extend(self._run_finish())
        return Applied(achieved=achieved, events=events, done=done)

    def halt(self) -> None:
        self._halted.set()
        if self.base is not None:
            self.base.Stop()

    def home(self) -> None:
        k = self.k
        if self.config.home_joints_deg is None:
            kind = k.Base_pb2.RequestedActionType()
            kind.action_type = k.Base_pb2.REACH_JOINT_ANGLES
            actions = self.base.ReadAllActions(kind)
            handle = next((a.handle for a in actions.action_list if a.name == "Home"), None)
            if handle is None:
                raise RobotError("the arm has no 'Home' action; set home_joints_deg in the "
                                 "Kinova config")
            self._wait(lambda: self.base.ExecuteActionFromReference(handle), "home")
            return
        self._reach_joints(list(self.config.home_joints_deg), "home")

    def set_gripper(self, value: float) -> None:
        k = self.k
        cmd = k.Base_pb2.GripperCommand()
        cmd.mode = k.Base_pb2.GRIPPER_POSITION
        finger = cmd.gripper.finger.add()
        finger.finger_identifier = 1
        finger.value = float(value)
        self.base.SendGripperCommand(cmd)
        time.sleep(self.config.gripper_settle_s)

    # ------------------------------------------------------------------ moves
    def _feedback(self) -> Any:
        return self.cyclic.RefreshFeedback()

    def _reach_relative(self, delta) -> None:
        k = self.k
        fb = self._feedback().base
        action = k.Base_pb2.Action()
        action.name = "recovlm relative move"
        action.application_data = ""
        pose = action.reach_pose.target_pose
        pose.x = fb.tool_pose_x + float(delta[0])
        pose.y = fb.tool_pose_y + float(delta[1])
        pose.z = fb.tool_pose_z + float(delta[2])
        pose.theta_x = fb.tool_pose_theta_x
        pose.theta_y = fb.tool_pose_theta_y
        pose.theta_z = fb.tool_pose_theta_z
        speed = action.reach_pose.constraint.speed
        speed.translation = self.config.speed_mps
        speed.orientation = self.config.rotation_speed_dps
        self._wait(lambda: self.base.ExecuteAction(action), "relative move")

    def _turn_joint(self, degrees: float) -> None:
        joints = [j.value for j in self.base.GetMeasuredJointAngles().joint_angles]
        j = self.config.rotate_joint
        if j >= len(joints):
            raise RobotError(f"rotate_joint {j}: the arm has {len(joints)} joints")
        joints[j] += float(degrees)
        self._reach_joints(joints, "rotation")

    def _reach_joints(self, joints: list[float], what: str) -> None:
        k = self.k
        count = self.base.GetActuatorCount().count
        if len(joints) != count:
            raise RobotError(f"{what}: {len(joints)} joint angles for an arm with {count}")
        action = k.Base_pb2.Action()
        action.name = f"recovlm {what}"
        action.application_data = ""
        for i, value in enumerate(joints):
            angle = action.reach_joint_angles.joint_angles.joint_angles.add()
            angle.joint_identifier = i
            angle.value = float(value)
        self._wait(lambda: self.base.ExecuteAction(action), what)

    def _wait(self, start, what: str) -> None:
        """Start an action and wait for its END (the release's check_for_end_or_abort)."""
        k = self.k
        done = threading.Event()
        outcome: dict[str, Any] = {}

        def check(notification: Any) -> None:
            event = notification.action_event
            if event in (k.Base_pb2.ACTION_END, k.Base_pb2.ACTION_ABORT):
                outcome["event"] = event
                outcome["why"] = getattr(notification, "abort_details", None)
                done.set()

        handle = self.base.OnNotificationActionTopic(check, k.Base_pb2.NotificationOptions())
        try:
            try:
                start()
            except Exception as err:  # KServerException: e.g. a target out of reach
                raise RobotError(f"the arm refused the {what}: {err}") from None
            deadline = time.monotonic() + self.config.action_timeout_s
            while not done.wait(0.05):
                if self._halted.is_set():
                    raise RobotError(f"{what} stopped (POST /stop)")
                if time.monotonic() > deadline:
                    self.base.Stop()
                    raise RobotError(f"{what}: no end of the action within "
                                     f"{self.config.action_timeout_s} s; the arm was stopped")
        finally:
            self.base.Unsubscribe(handle)
        if outcome["event"] == k.Base_pb2.ACTION_ABORT:
            if self._halted.is_set():  # our own Base.Stop() aborted it
                raise RobotError(f"{what} stopped (POST /stop)")
            detail = outcome.get("why")
            raise RobotError(f"the arm aborted the {what}"
                             + (f" ({k.Base_pb2.SubErrorCodes.Name(detail)})"
                                if detail and hasattr(k.Base_pb2, "SubErrorCodes") else ""))

    def _run_finish(self) -> list[str]:
        events = []
        f = self._finish
        if f.get("close_gripper"):
            self.set_gripper(self.config.gripper_closed)
            events.append("gripper closed")
        if f.get("lift_m"):
            self._reach_relative((0.0, 0.0, float(f["lift_m"])))
            events.append(f"lifted {float(f['lift_m']) * 100:.1f} cm")
        return events


def _wrap_deg(d: float) -> float:
    return (d + 180.0) % 360.0 - 180.0
