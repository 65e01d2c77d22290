"""Fakes of the vendor APIs the Kinova driver uses: the Kortex API (``kortex_api``) and
``pyrealsense2``, as module trees to put in ``sys.modules``.

They are faithful in what the driver can get wrong: the same module paths and class names,
protobuf-like messages that refuse unknown fields and wrong types (as generated protobuf
classes do), repeated fields with ``add()``, notifications delivered from another thread,
and the failure modes of the real calls: an action that ends in ``ACTION_ABORT``, one whose
notification never comes, a call that raises ``KServerException``, a refused session, a
camera that is not connected or sends no frame. The arm moves a tool pose: a ``ReachPose``
goes to its target at the requested speed (time scaled down), a ``ReachJointAngles`` that
turns joint 0 swings the tool about the base axis. The top camera draws the target-reach scene
(green goal, red marker, blue cube under the tool) in BGR, so the reference perception can
close the loop through the real driver code.
"""

from __future__ import annotations

import sys
import threading
import types
from typing import Any

import numpy as np

# ----------------------------------------------------------------------- protobuf-like


class _Repeated(list):
    def __init__(self, factory):
        super().__init__()
        self._factory = factory

    def add(self):
        item = self._factory()
        self.append(item)
        return item


class _Message:
    """Fields: name -> type (float, int, str) or a _Message subclass or ("repeated", cls)."""

    FIELDS: dict[str, Any] = {}

    def __init__(self, **values):
        object.__setattr__(self, "_touched", False)
        for name, kind in self.FIELDS.items():
            if isinstance(kind, tuple):
                object.__setattr__(self, name, _Repeated(kind[1]))
            elif isinstance(kind, type) and issubclass(kind, _Message):
                object.__setattr__(self, name, kind())
            else:
                object.__setattr__(self, name, kind())
        for k, v in values.items():
            setattr(self, k, v)

    def __setattr__(self, name, value):
        kind = self.FIELDS.get(name)
        if kind is None:
            raise AttributeError(f"Protocol message {type(self).__name__} has no field {name}")
        if isinstance(kind, tuple) or (isinstance(kind, type) and issubclass(kind, _Message)):
            raise AttributeError(f"Assignment not allowed to composite field {name}")
        if kind is float and (not isinstance(value, (int, float)) or isinstance(value, bool)):
            raise TypeError(f"{value!r} has type {type(value).__name__}, but expected float")
        if kind is int and not isinstance(value, int):
            raise TypeError(f"{value!r} has type {type(value).__name__}, but expected int")
        if kind is str and not isinstance(value, str):
            raise TypeError(f"{value!r} has type {type(value).__name__}, but expected str")
        object.__setattr__(self, name, kind(value))
        object.__setattr__(self, "_touched", True)

    def touched(self) -> bool:
        if self._touched:
            return True
        for name, kind in self.FIELDS.items():
            v = getattr(self, name)
            if isinstance(v, _Repeated) and len(v):
                return True
            if isinstance(v, _Message) and v.touched():
                return True
        return False


def _msg(type_name: str, /, **fields) -> type:
    return type(type_name, (_Message,), {"FIELDS": fields})


Pose_ = _msg("Pose", x=float, y=float, z=float, theta_x=float, theta_y=float, theta_z=float)
CartesianSpeed = _msg("CartesianSpeed", translation=float, orientation=float)
CartesianTrajectoryConstraint = _msg("CartesianTrajectoryConstraint", speed=CartesianSpeed)
ConstrainedPose = _msg("ConstrainedPose", target_pose=Pose_, constraint=CartesianTrajectoryConstraint)
JointAngle = _msg("JointAngle", joint_identifier=int, value=float)
JointAngles = _msg("JointAngles", joint_angles=("repeated", JointAngle))
ConstrainedJointAngles = _msg("ConstrainedJointAngles", joint_angles=JointAngles)
Action = _msg("Action", name=str, application_data=str, reach_pose=ConstrainedPose,
              reach_joint_angles=ConstrainedJointAngles)
Finger = _msg("Finger", finger_identifier=int, value=float)
Gripper = _msg("Gripper", finger=("repeated", Finger))
GripperCommand = _msg("GripperCommand", mode=int, gripper=Gripper)
RequestedActionType = _msg("RequestedActionType", action_type=int)
ServoingModeInformation = _msg("ServoingModeInformation", servoing_mode=int)
NotificationOptions = _msg("NotificationOptions")
CreateSessionInfo = _msg("CreateSessionInfo", username=str, password=str,
                         session_inactivity_timeout=int, connection_inactivity_timeout=int)

ACTION_START, ACTION_END, ACTION_ABORT = 0, 1, 2
GRIPPER_POSITION, GRIPPER_SPEED = 3, 2
REACH_JOINT_ANGLES, REACH_POSE = 7, 6
SINGLE_LEVEL_SERVOING = 2


class KServerException(Exception):
    pass


# ----------------------------------------------------------------------------- the arm
class FakeArm:
    """The state behind the fake API, and the knobs a test turns."""

    TIME_SCALE = 0.02  # a 4 cm move at 5 cm/s takes 0.8 s on a real arm, 16 ms here
    HOME = [0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0]

    def __init__(self) -> None:
        self.pose = [0.50, 0.0, 0.20, 180.0, 0.0, 90.0]
        self.joints = list(self.HOME)
        self.gripper = 0.0
        self.password = "admin"
        self.calls: list[tuple[str, Any]] = []
        self.fail_next: str | None = None  # "abort" | "silent" | "refuse"
        self.fail_connect = False
        self.subscribers: dict[int, Any] = {}
        self.connected = False
        self.session = False
        self.stops = 0
        self._cancel = threading.Event()
        self.goal = (0.55, 0.03)
        self.camera_fault: str | None = None  # "no_frames"

    def _notify(self, event: int) -> None:
        for cb in list(self.subscribers.values()):
            cb(types.SimpleNamespace(action_event=event, abort_details=0))

    def execute(self, action: Action) -> None:
        pose_set = action.reach_pose.touched()
        joints_set = action.reach_joint_angles.touched()
        if pose_set == joints_set:
            raise KServerException("action has no (or two) action_parameters set")
        mode, self.fail_next = self.fail_next, None
        if mode == "refuse":
            raise KServerException("Server error name=INVALID_PARAM")
        self._cancel.clear()
        if pose_set:
            t = action.reach_pose.target_pose
            target = [t.x, t.y, t.z, t.theta_x, t.theta_y, t.theta_z]
            speed = action.reach_pose.constraint.speed.translation or 0.1
            reachable = float(np.linalg.norm(target[:3])) < 0.9
            duration = float(np.linalg.norm(np.subtract(target[:3], self.pose[:3]))) / speed

            def apply():
                self.pose = target
        else:
            angles = [j.value for j in action.reach_joint_angles.joint_angles.joint_angles]
            if len(angles) != len(self.joints):
                raise KServerException("wrong number of joint angles")
            reachable, duration = True, 0.5
            turn = np.deg2rad(angles[0] - self.joints[0])

            def apply():
                c, s = np.cos(turn), np.sin(turn)
                x, y = self.pose[0], self.pose[1]
                self.pose = [c * x - s * y, s * x + c * y, self.pose[2], self.pose[3],
                             self.pose[4], self.pose[5] + float(np.rad2deg(turn))]
                self.joints = angles

        def run():
            self._notify(ACTION_START)
            if mode == "silent":
                return
            if self._cancel.wait(duration * self.TIME_SCALE):
                self._notify(ACTION_ABORT)
                return
            if mode == "abort" or not reachable:
                self._notify(ACTION_ABORT)
                return
            apply()
            self._notify(ACTION_END)

        threading.Thread(target=run, daemon=True).start()

    def stop(self) -> None:
        self.stops += 1
        self._cancel.set()

    def frame(self, serial: str) -> np.ndarray:
        """BGR: the target-reach scene seen from above (+x right, +y up, 600 px/m)."""
        img = np.full((480, 640, 3), 200, np.uint8)

        def px(x, y):
            return int(round(320 + (x - 0.5) * 600)), int(round(240 - y * 600))

        def square(x, y, half_m, bgr):
            u, v = px(x, y)
            h = int(round(half_m * 600))
            img[max(v - h, 0):max(v + h, 0), max(u - h, 0):max(u + h, 0)] = bgr

        square(*self.goal, 0.06, (0, 160, 0))
        square(*self.goal, 0.0125, (0, 0, 220))
        square(self.pose[0], self.pose[1], 0.02, (200, 40, 0))
        return img


# ----------------------------------------------------------------------- kortex_api modules
def kortex_modules(arm: FakeArm) -> dict[str, types.ModuleType]:
    def module(name: str, **attrs) -> types.ModuleType:
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        return m

    class TCPTransport:
        def connect(self, ip, port):
            arm.calls.append(("connect", (ip, port)))
            if arm.fail_connect:
                raise ConnectionRefusedError(f"connect to {ip}:{port} refused")
            arm.connected = True

        def disconnect(self):
            arm.calls.append(("disconnect", None))
            arm.connected = False

    class RouterClient:
        def __init__(self, transport, error_callback):
            self.transport = transport

        @staticmethod
        def basicErrorCallback(exception):
            print("router error", exception)

    class SessionManager:
        def __init__(self, router):
            self.router = router

        def CreateSession(self, info):
            arm.calls.append(("CreateSession", info.username))
            if info.password != arm.password:
                raise KServerException("Server error name=SESSION_NOT_AUTHENTICATED")
            arm.session = True

        def CloseSession(self):
            arm.session = False

    class BaseClient:
        def __init__(self, router):
            self.router = router
            self._next = 1

        def _need(self):
            if not (arm.connected and arm.session):
                raise KServerException("no session")

        def SetServoingMode(self, mode):
            arm.calls.append(("SetServoingMode", mode.servoing_mode))

        def OnNotificationActionTopic(self, callback, options):
            if not isinstance(options, NotificationOptions):
                raise TypeError("options must be a NotificationOptions")
            handle = types.SimpleNamespace(identifier=self._next)
            self._next += 1
            arm.subscribers[handle.identifier] = callback
            return handle

        def Unsubscribe(self, handle):
            arm.subscribers.pop(handle.identifier)

        def ExecuteAction(self, action):
            self._need()
            arm.calls.append(("ExecuteAction", action))
            arm.execute(action)

        def ExecuteActionFromReference(self, handle):
            self._need()
            arm.calls.append(("ExecuteActionFromReference", handle))
            home = Action()
            for i, v in enumerate(FakeArm.HOME):
                a = home.reach_joint_angles.joint_angles.joint_angles.add()
                a.joint_identifier, a.value = i, v
            arm.execute(home)

        def ReadAllActions(self, requested):
            return types.SimpleNamespace(action_list=[
                types.SimpleNamespace(name="Retract", handle="h-retract"),
                types.SimpleNamespace(name="Home", handle="h-home")])

        def Stop(self):
            arm.calls.append(("Stop", None))
            arm.stop()

        def GetMeasuredJointAngles(self):
            return types.SimpleNamespace(joint_angles=[
                types.SimpleNamespace(joint_identifier=i, value=v)
                for i, v in enumerate(arm.joints)])

        def GetActuatorCount(self):
            return types.SimpleNamespace(count=len(arm.joints))

        def SendGripperCommand(self, command):
            if command.mode != GRIPPER_POSITION or len(command.gripper.finger) != 1:
                raise KServerException("bad gripper command")
            arm.calls.append(("SendGripperCommand", command.gripper.finger[0].value))
            arm.gripper = command.gripper.finger[0].value

    class BaseCyclicClient:
        def __init__(self, router):
            pass

        def RefreshFeedback(self):
            x, y, z, tx, ty, tz = arm.pose
            return types.SimpleNamespace(base=types.SimpleNamespace(
                tool_pose_x=x, tool_pose_y=y, tool_pose_z=z, tool_pose_theta_x=tx,
                tool_pose_theta_y=ty, tool_pose_theta_z=tz))

    base_pb2 = module("kortex_api.autogen.messages.Base_pb2", Action=Action,
                      GripperCommand=GripperCommand, RequestedActionType=RequestedActionType,
                      ServoingModeInformation=ServoingModeInformation,
                      NotificationOptions=NotificationOptions, ACTION_START=ACTION_START,
                      ACTION_END=ACTION_END, ACTION_ABORT=ACTION_ABORT,
                      GRIPPER_POSITION=GRIPPER_POSITION, GRIPPER_SPEED=GRIPPER_SPEED,
                      REACH_JOINT_ANGLES=REACH_JOINT_ANGLES, REACH_POSE=REACH_POSE,
                      SINGLE_LEVEL_SERVOING=SINGLE_LEVEL_SERVOING)
    return {
        "kortex_api": module("kortex_api"),
        "kortex_api.TCPTransport": module("kortex_api.TCPTransport", TCPTransport=TCPTransport),
        "kortex_api.RouterClient": module("kortex_api.RouterClient", RouterClient=RouterClient),
        "kortex_api.SessionManager": module("kortex_api.SessionManager",
                                            SessionManager=SessionManager),
        "kortex_api.autogen": module("kortex_api.autogen"),
        "kortex_api.autogen.client_stubs": module("kortex_api.autogen.client_stubs"),
        "kortex_api.autogen.client_stubs.BaseClientRpc": module(
            "kortex_api.autogen.client_stubs.BaseClientRpc", BaseClient=BaseClient),
        "kortex_api.autogen.client_stubs.BaseCyclicClientRpc": module(
            "kortex_api.autogen.client_stubs.BaseCyclicClientRpc",
            BaseCyclicClient=BaseCyclicClient),
        "kortex_api.autogen.messages": module("kortex_api.autogen.messages"),
        "kortex_api.autogen.messages.Base_pb2": base_pb2,
        "kortex_api.autogen.messages.Session_pb2": module(
            "kortex_api.autogen.messages.Session_pb2", CreateSessionInfo=CreateSessionInfo),
        "kortex_api.Exceptions": module("kortex_api.Exceptions"),
        "kortex_api.Exceptions.KServerException": module(
            "kortex_api.Exceptions.KServerException", KServerException=KServerException),
    }


# ----------------------------------------------------------------------- pyrealsense2
def realsense_module(arm: FakeArm, serials: tuple[str, ...] = ("851112062064",)) -> types.ModuleType:
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(color="color", depth="depth")
    rs.format = types.SimpleNamespace(bgr8="bgr8", rgb8="rgb8", z16="z16")

    class config:
        def __init__(self):
            self.device = None
            self.streams = []

        def enable_device(self, serial):
            if not isinstance(serial, str):
                raise TypeError("enable_device(): serial must be a str")
            self.device = serial

        def enable_stream(self, stream, width, height, fmt, fps):
            self.streams.append((stream, width, height, fmt, fps))

    class _Frame:
        def __init__(self, data):
            self._data = data

        def get_data(self):
            return self._data

        def __bool__(self):
            return self._data is not None

    class pipeline:
        def __init__(self):
            self.started = False

        def start(self, cfg):
            if cfg.device not in serials:
                raise RuntimeError("No device connected")
            if not cfg.streams or cfg.streams[0][3] != "bgr8":
                raise RuntimeError("Couldn't resolve requests")
            self.cfg, self.started = cfg, True

        def wait_for_frames(self, timeout_ms=5000):
            if not self.started:
                raise RuntimeError("wait_for_frames cannot be called before start()")
            if arm.camera_fault == "no_frames":
                raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
            return types.SimpleNamespace(
                get_color_frame=lambda: _Frame(arm.frame(self.cfg.device)),
                get_depth_frame=lambda: _Frame(None))

        def stop(self):
            if not self.started:
                raise RuntimeError("stop() cannot be called before start()")
            self.started = False

    rs.config, rs.pipeline = config, pipeline
    return rs


def install(monkeypatch, arm: FakeArm) -> None:
    """Put the fake vendor packages where ``import kortex_api`` / ``pyrealsense2`` look."""
    for name, mod in kortex_modules(arm).items():
        monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.setitem(sys.modules, "pyrealsense2", realsense_module(arm))
