"""Build the Kinova Gen3 + Robotiq 2F-85 model as an ``MjSpec`` from the cached robosuite files.

What we change on the way in, and why:
- the gripper XML declares the mesh ``robotiq_arg2f_base_link`` twice, once with a file that is
  not in the wheel: we drop the entry whose file is missing;
- the arm ships torque motors for a learned controller: we replace them with joint position
  servos and turn on gravity compensation, so a joint target is held without a torque loop;
- robosuite draws collision meshes in geom group 0 beside the visual meshes: we move them to a
  hidden group so renders show each link once;
- helper sites (grip site, frame axes) are moved to a site group the renderer hides;
- the ``eef`` frame is moved to the pinch point between the finger pads.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np

from recovlm.assets import require_assets

ARM_JOINTS = tuple(f"Actuator{i}" for i in range(1, 8))
# Gen3 "retract"-like start pose, gripper pointing down over the table.
HOME_QPOS = np.array([0.0, 0.65, 0.0, 1.89, 0.0, 0.6, -np.pi / 2])
# Servo gains per joint (N m / rad); the big joints carry the arm, the wrist is light.
SERVO_KP = np.array([1500.0, 1500.0, 1000.0, 1000.0, 400.0, 400.0, 300.0])
SERVO_DAMPING_RATIO = 1.0
ARMATURE = 0.05
COLLISION_GROUP = 3  # hidden by the default MjvOption
VISUAL_GROUP = 1  # the arm's and gripper's visual meshes, as shipped
HELPER_SITE_GROUP = 4
GRIPPER_PREFIX = "gripper/"
EEF_BODY = GRIPPER_PREFIX + "eef"
GRIPPER_ACTUATORS = (GRIPPER_PREFIX + "finger_1", GRIPPER_PREFIX + "finger_2")
GRIPPER_OPEN, GRIPPER_CLOSED = 0.0, 0.8
# robosuite puts the gripper's "eef" frame 2 cm beyond the fingertip pads; we move it to the
# point between the pads, so "the gripper position" is where a grasped object's centre sits.
EEF_Z = 0.125


@dataclass(frozen=True)
class RobotNames:
    """Names of the parts of the compiled robot a controller needs."""

    arm_joints: tuple[str, ...] = ARM_JOINTS
    arm_actuators: tuple[str, ...] = tuple(f"servo_j{i}" for i in range(1, 8))
    gripper_actuators: tuple[str, ...] = GRIPPER_ACTUATORS
    eef_body: str = EEF_BODY
    hand_body: str = "right_hand"


def _gripper_spec(root: str) -> mujoco.MjSpec:
    gdir = os.path.join(root, "grippers")
    tree = ET.parse(os.path.join(gdir, "robotiq_gripper_85.xml"))
    asset = tree.getroot().find("asset")
    for mesh in list(asset):
        if not os.path.exists(os.path.join(gdir, mesh.get("file", ""))):
            asset.remove(mesh)
    spec = mujoco.MjSpec.from_string(ET.tostring(tree.getroot(), encoding="unicode"))
    spec.meshdir = gdir
    spec.compiler.degree = False
    spec.body("eef").pos = np.array([0.0, 0.0, EEF_Z])
    # The finger links touch each other when the hand closes on nothing; those contacts only
    # make the linkage chatter, so the gripper's own bodies do not collide with each other.
    bodies = [b.name for b in spec.bodies if b.name and b.name != "world"]
    for i, a in enumerate(bodies):
        for b in bodies[i + 1:]:
            spec.add_exclude(bodyname1=a, bodyname2=b)
    return spec


def _tidy_geoms_and_sites(body: mujoco.MjsBody) -> None:
    for geom in body.geoms:
        if geom.contype != 0 or geom.conaffinity != 0:
            if geom.group in (0,):
                geom.group = COLLISION_GROUP
    for site in body.sites:
        site.group = HELPER_SITE_GROUP
    for child in body.bodies:
        _tidy_geoms_and_sites(child)


def _set_gravcomp(body: mujoco.MjsBody) -> None:
    body.gravcomp = 1.0
    for child in body.bodies:
        _set_gravcomp(child)


def build_robot_spec(base_pos=(0.0, 0.0, 0.0)) -> mujoco.MjSpec:
    """Return the arm with the gripper attached, ready to be attached to a scene."""
    root = str(require_assets())
    arm = mujoco.MjSpec.from_file(os.path.join(root, "robots", "kinova3", "robot.xml"))
    arm.compiler.degree = False

    # Torque motors -> position servos with critical damping from the link inertia scale.
    for act in list(arm.actuators):
        arm.delete(act)
    for i, joint_name in enumerate(ARM_JOINTS):
        joint = arm.joint(joint_name)
        joint.armature = ARMATURE
        joint.damping = np.array([0.5, 0.0, 0.0])
        act = arm.add_actuator()
        act.name = f"servo_j{i + 1}"
        act.target = joint_name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        kp = float(SERVO_KP[i])
        kv = 2.0 * SERVO_DAMPING_RATIO * np.sqrt(kp * (ARMATURE + 0.3))
        act.set_to_position(kp=kp, kv=kv)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = np.array([-39.0, 39.0]) if i < 4 else np.array([-9.0, 9.0])

    gripper = _gripper_spec(root)
    hand = arm.body("right_hand")
    frame = hand.add_frame()
    frame.attach_body(gripper.worldbody.first_body(), GRIPPER_PREFIX, "")

    base = arm.worldbody.first_body()
    base.pos = np.array(base_pos, dtype=float)
    _set_gravcomp(base)
    _tidy_geoms_and_sites(base)
    for cam in list(arm.cameras):  # robosuite's cameras point at its own scene layout
        arm.delete(cam)
    return arm
