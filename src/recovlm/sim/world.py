"""A compiled scene you can move, grasp with and photograph.

:class:`World` owns the MuJoCo model and data, the arm's Cartesian controller (IK -> joint
servo targets -> physics until it settles), the gripper, "holding" (a weld that keeps an object
in the hand the way a firm grasp would), and one offscreen renderer reused for every frame.
Tasks talk to the robot only through this class, so a real robot could stand behind the same
methods.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import mujoco
import numpy as np

from recovlm import numerics
from recovlm.sim.gl import RenderingUnavailableError, gl_problem
from recovlm.sim.ik import ArmIK, orientation_error
from recovlm.sim.render import OffscreenRenderer
from recovlm.sim.robot import GRIPPER_CLOSED, GRIPPER_OPEN, HOME_QPOS, RobotNames
from recovlm.sim.scene import IMAGE_HEIGHT, IMAGE_WIDTH, CameraSpec

__all__ = ["CameraSpec", "MoveResult", "World", "down_orientation", "rot_z"]


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def down_orientation(yaw: float = 0.0) -> np.ndarray:
    """Gripper pointing straight down (approach axis -z), rotated by ``yaw`` about world z."""
    base = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    return numerics.matmul(rot_z(yaw), base)


@dataclass
class MoveResult:
    """What a Cartesian move achieved: the end-effector displacement and the settle effort."""

    requested: np.ndarray
    achieved: np.ndarray
    position_error_m: float
    physics_steps: int
    contacts: list[str] = field(default_factory=list)


class World:
    """A MuJoCo scene with the Kinova arm, its Cartesian controller and a renderer."""

    SETTLE_VEL_TOL = 2e-3   # rad/s: joints this slow count as still
    POSITION_TOL = 2e-4     # m: closed-loop IK corrections stop within this of the target
    MOVE_SECONDS = 0.25     # servo targets are ramped over this time to avoid a jolt

    def __init__(self, spec: mujoco.MjSpec, names: RobotNames | None = None,
                 width: int = IMAGE_WIDTH, height: int = IMAGE_HEIGHT):
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.names = names or RobotNames()
        m = self.model
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.names.arm_joints]
        self.base_joint = jids[0]  # the arm's first joint: the base, about the vertical
        self.arm_qpos_adr = np.array([m.jnt_qposadr[j] for j in jids])
        self.arm_dof_adr = np.array([m.jnt_dofadr[j] for j in jids])
        ranges = np.array([m.jnt_range[j] if m.jnt_limited[j] else [0.0, 0.0] for j in jids])
        self.arm_act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
                                 for a in self.names.arm_actuators])
        self.grip_act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
                                  for a in self.names.gripper_actuators])
        self.eef_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self.names.eef_body)
        self.ik = ArmIK(m, self.names.eef_body, self.arm_qpos_adr, self.arm_dof_adr, ranges)
        self.target_mat = down_orientation()
        self.width, self.height = width, height
        self._renderer: OffscreenRenderer | None = None
        self._sized: dict[tuple[int, int], OffscreenRenderer] = {}
        self._scene_option = mujoco.MjvOption()
        self._scene_option.sitegroup[:] = 0
        self._hold_eq = self._find_hold_equality()
        #: geom ids left out of segmentation renders (see :meth:`render_geom_ids`)
        self.segmentation_skip = np.zeros(0, int)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.arm_qpos_adr] = HOME_QPOS
        self.data.ctrl[self.arm_act] = HOME_QPOS
        self.data.ctrl[self.grip_act] = GRIPPER_OPEN
        if self._hold_eq is not None:
            self.data.eq_active[self._hold_eq] = 0
        self.held_body: int | None = None
        mujoco.mj_forward(self.model, self.data)

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    def body_mat(self, name: str) -> np.ndarray:
        return self.data.body(name).xmat.reshape(3, 3).copy()

    def ee_pos(self) -> np.ndarray:
        return self.data.xpos[self.eef_id].copy()

    def ee_mat(self) -> np.ndarray:
        return self.data.xmat[self.eef_id].reshape(3, 3).copy()

    def ee_yaw(self) -> float:
        """Heading of the gripper's x axis in the table plane (radians)."""
        x_axis = self.ee_mat()[:, 0]
        return math.atan2(x_axis[1], x_axis[0])

    def set_free_body_pose(self, body: str, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        jid = self.model.body(body).jntadr[0]
        adr = self.model.jnt_qposadr[jid]
        self.data.qpos[adr:adr + 3] = pos
        self.data.qpos[adr + 3:adr + 7] = quat
        dof = self.model.jnt_dofadr[jid]
        self.data.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------- control
    def teleport_ee(self, pos, mat: np.ndarray | None = None) -> float:
        """Put the gripper at a pose instantly (for episode starts); returns the IK error."""
        if mat is not None:
            self.target_mat = np.asarray(mat, float)
        q, err = self.ik.solve(self.data.qpos, np.asarray(pos, float), self.target_mat, 300)
        self.data.qpos[self.arm_qpos_adr] = q
        self.data.qvel[:] = 0.0
        self.data.ctrl[self.arm_act] = q
        mujoco.mj_forward(self.model, self.data)
        return err

    def move_ee(self, delta, delta_yaw: float = 0.0, max_corrections: int = 4) -> MoveResult:
        """Move the gripper by ``delta`` metres (world frame) and ``delta_yaw`` radians.

        The joint targets are ramped, physics runs until the arm is still, and the residual is
        corrected in closed loop, so the achieved move matches the request to a fraction of a
        millimetre even with a load in the hand.
        """
        delta = np.asarray(delta, float)
        start = self.ee_pos()
        target = start + delta
        self.target_mat = numerics.matmul(rot_z(delta_yaw), self.target_mat)
        steps = 0
        q_goal, _ = self.ik.solve(self.data.qpos, target, self.target_mat)
        steps += self._ramp_to(q_goal)
        steps += self.settle()
        for _ in range(max_corrections):
            residual = target - self.ee_pos()
            rot_res = numerics.norm(orientation_error(self.ee_mat(), self.target_mat))
            if numerics.norm(residual) < self.POSITION_TOL and rot_res < 2e-3:
                break
            q_fix, _ = self.ik.solve(self.data.qpos, target, self.target_mat)
            # The servos sag under load by a steady offset; shift their targets by the joint
            # motion IK says is still missing, from where the arm actually is.
            self.data.ctrl[self.arm_act] += q_fix - self.data.qpos[self.arm_qpos_adr]
            steps += self.settle()
        achieved = self.ee_pos() - start
        return MoveResult(delta, achieved, numerics.norm(target - self.ee_pos()), steps,
                          self.robot_contacts())

    def base_axis(self) -> np.ndarray:
        """A point on the base joint's (vertical) axis, in the world frame."""
        return self.data.xanchor[self.base_joint].copy()

    def turn_base(self, delta_yaw: float) -> MoveResult:
        """Turn joint 0, the base, by ``delta_yaw`` radians (counter-clockwise seen from
        above), every other joint held: the gripper swings along its arc about the base and
        turns with it, as the release's rotation does (``step_joint_tcp_rot_90``)."""
        axis, here = self.base_axis(), self.ee_pos()
        wanted = numerics.matmul(rot_z(delta_yaw), here - axis) + axis - here
        self.target_mat = numerics.matmul(rot_z(delta_yaw), self.target_mat)
        q_goal = self.data.ctrl[self.arm_act].copy()
        q_goal[0] += delta_yaw * (1.0 if self.data.xaxis[self.base_joint][2] > 0 else -1.0)
        steps = self._ramp_to(q_goal) + self.settle()
        achieved = self.ee_pos() - here
        return MoveResult(wanted, achieved, numerics.norm(wanted - achieved), steps,
                          self.robot_contacts())

    def _ramp_to(self, q_goal: np.ndarray) -> int:
        q_start = self.data.ctrl[self.arm_act].copy()
        n = max(1, int(self.MOVE_SECONDS / self.model.opt.timestep))
        for i in range(1, n + 1):
            self.data.ctrl[self.arm_act] = q_start + (q_goal - q_start) * (i / n)
            mujoco.mj_step(self.model, self.data)
        return n

    def settle(self, max_steps: int = 1500, min_steps: int = 50) -> int:
        """Step physics until the arm stops moving (or ``max_steps``); returns steps taken."""
        for i in range(max_steps):
            mujoco.mj_step(self.model, self.data)
            if i >= min_steps and np.max(np.abs(self.data.qvel[self.arm_dof_adr])) < self.SETTLE_VEL_TOL:
                return i + 1
        return max_steps

    def set_gripper(self, closed: bool, settle_steps: int = 400) -> None:
        """Open, or close all the way (on nothing, or as far as an object lets the fingers)."""
        self.data.ctrl[self.grip_act] = GRIPPER_CLOSED if closed else GRIPPER_OPEN
        for _ in range(settle_steps):
            mujoco.mj_step(self.model, self.data)

    def close_on(self, body: str, squeeze: float = 0.03, max_steps: int = 600) -> bool:
        """Close the fingers until both pads touch ``body``, then squeeze a little more.

        A position-servoed gripper told to close fully would keep pushing through the object;
        stopping at contact (plus ``squeeze`` radians) gives a firm, bounded grip force, which
        is how a force-limited real gripper behaves. Returns whether both fingers touch.
        """
        target_id = self.model.body(body).id
        ctrl = float(self.data.ctrl[self.grip_act[0]])
        rate = 0.8 / 300.0
        touching = False
        for _ in range(max_steps):
            touching = self._fingers_touching(target_id)
            if touching:
                break
            ctrl = min(GRIPPER_CLOSED, ctrl + rate)
            self.data.ctrl[self.grip_act] = ctrl
            mujoco.mj_step(self.model, self.data)
        self.data.ctrl[self.grip_act] = min(GRIPPER_CLOSED, self.gripper_opening() + squeeze)
        for _ in range(100):
            mujoco.mj_step(self.model, self.data)
        return touching

    def _fingers_touching(self, body_id: int) -> bool:
        """Both a body whose name says left and one whose name says right touch ``body_id``
        (vectorised over the contacts: it runs at every physics step of a close)."""
        m, d = self.model, self.data
        if not d.ncon:
            return False
        if getattr(self, "_body_side", None) is None or len(self._body_side) != m.nbody:
            # per body: 1 left, 2 right, 0 neither (left wins where a name says both)
            self._body_side = np.array([1 if "left" in m.body(i).name else
                                        2 if "right" in m.body(i).name else 0
                                        for i in range(m.nbody)], dtype=np.int8)
        bodies = m.geom_bodyid[d.contact.geom[: d.ncon]]
        other = np.where(bodies[:, 0] == body_id, bodies[:, 1],
                         np.where(bodies[:, 1] == body_id, bodies[:, 0], -1))
        sides = self._body_side[other[other >= 0]]
        return bool((sides == 1).any() and (sides == 2).any())

    def gripper_opening(self) -> float:
        """Finger joint angle, 0 (open) to 0.8 (closed), averaged over both fingers."""
        jnt = [self.model.actuator_trnid[a, 0] for a in self.grip_act]
        return float(np.mean([self.data.qpos[self.model.jnt_qposadr[j]] for j in jnt]))

    # ---------------------------------------------------------------- holding
    def _find_hold_equality(self) -> int | None:
        eid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_EQUALITY, "hold")
        return None if eid < 0 else eid

    def hold(self) -> None:
        """Weld the object named by the scene's ``hold`` equality to the hand, where it is now."""
        if self._hold_eq is None:
            raise RuntimeError("this scene has no 'hold' equality; add one with sim.scene helpers")
        eq = self._hold_eq
        b1, b2 = self.model.eq_obj1id[eq], self.model.eq_obj2id[eq]
        p1, r1 = self.data.xpos[b1], self.data.xmat[b1].reshape(3, 3)
        p2, r2 = self.data.xpos[b2], self.data.xmat[b2].reshape(3, 3)
        rel_pos = numerics.matmul(r1.T, p2 - p1)
        rel_quat = np.zeros(4)
        mujoco.mju_mat2Quat(rel_quat, numerics.matmul(r1.T, r2).reshape(-1))
        self.model.eq_data[eq, :3] = 0.0
        self.model.eq_data[eq, 3:6] = rel_pos
        self.model.eq_data[eq, 6:10] = rel_quat
        self.model.eq_data[eq, 10] = 1.0
        self.data.eq_active[eq] = 1
        self.held_body = int(b2)

    def release(self) -> None:
        if self._hold_eq is not None:
            self.data.eq_active[self._hold_eq] = 0
        self.held_body = None

    def robot_contacts(self) -> list[str]:
        """Names of geoms the robot touches now, other than a held object (for collision logs)."""
        m, d = self.model, self.data
        robot_root = m.body("base").id if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base") >= 0 else 0
        hits = set()
        for c in d.contact[: d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            r1 = m.body_rootid[b1] == robot_root
            r2 = m.body_rootid[b2] == robot_root
            if r1 != r2:
                other = c.geom2 if r1 else c.geom1
                if m.geom_bodyid[other] == self.held_body:
                    continue
                hits.add(m.geom(other).name or f"geom{other}")
        return sorted(hits)

    # -------------------------------------------------------------- cameras
    @property
    def renderer(self) -> OffscreenRenderer:
        if self._renderer is None:
            if gl_problem():
                raise RenderingUnavailableError(gl_problem())
            try:
                self._renderer = OffscreenRenderer(self.model, self.height, self.width)
            except mujoco.FatalError as err:
                raise RenderingUnavailableError(
                    f"MuJoCo could not create an OpenGL context ({err}). Import recovlm before "
                    "mujoco, or set MUJOCO_GL=egl (or osmesa) before starting Python."
                ) from err
        return self._renderer

    def render(self, camera: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """An RGB frame (H x W x 3, uint8) from a named camera (a new array each call);
        ``size`` (height, width): from a renderer of that size instead (a small one: a GIF's
        frames at a fraction of the full frame's cost)."""
        r = self.renderer if size is None else self._sized_renderer(size)
        r.update_scene(self.data, camera=camera, scene_option=self._scene_option)
        return r.render()

    def _sized_renderer(self, size: tuple[int, int]) -> OffscreenRenderer:
        self.renderer  # noqa: B018  (the main one first: the same checks of the GL)
        if size not in self._sized:
            self._sized[size] = OffscreenRenderer(self.model, *size)
        return self._sized[size]

    def render_geom_ids(self, camera: str) -> np.ndarray:
        """Per pixel (H x W, int32), the id of the geom a named camera sees there, -1 where
        it sees none, from MuJoCo's segmentation rendering (see :mod:`recovlm.sim.render`).

        The geoms in :attr:`segmentation_skip` (a scene variation's painted table and floor,
        which lie under everything) are left out: nothing looked up in a segmentation is
        behind them, and each is a draw call a varied frame would otherwise pay again."""
        r = self.renderer
        skip = self.segmentation_skip
        saved = self.model.geom_group[skip].copy()
        self.model.geom_group[skip] = 3  # hidden by the default MjvOption
        try:
            r.update_scene(self.data, camera=camera, scene_option=self._scene_option)
            return r.geom_ids()
        finally:
            self.model.geom_group[skip] = saved

    @contextmanager
    def hidden_geom_groups(self, *groups: int) -> Iterator[None]:
        """Render (and segment) without the geoms of these groups (the robot's visuals are
        group 1), e.g. to measure an object's box with nothing in front of it."""
        saved = self._scene_option.geomgroup.copy()
        for g in groups:
            self._scene_option.geomgroup[g] = 0
        try:
            yield
        finally:
            self._scene_option.geomgroup[:] = saved

    def project(self, camera: str, point) -> np.ndarray:
        """Pixel coordinates (u right, v down) of a world point in a camera's image."""
        cam = self.data.camera(camera)
        pos, mat = cam.xpos, cam.xmat.reshape(3, 3)
        local = numerics.matmul(mat.T, np.asarray(point, float) - pos)  # looks along -z, y up
        fovy = math.radians(float(self.model.camera(camera).fovy[0]))
        f = 0.5 * self.height / math.tan(0.5 * fovy)
        u = self.width / 2 + f * local[0] / -local[2]
        v = self.height / 2 - f * local[1] / -local[2]
        return np.array([u, v])

    def close(self) -> None:
        for r in [self._renderer, *self._sized.values()]:
            if r is not None:
                r.close()
        self._renderer, self._sized = None, {}

    def __del__(self):  # renderer holds a GL context
        try:
            self.close()
        except Exception:
            pass
