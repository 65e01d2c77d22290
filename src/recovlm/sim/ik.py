"""Damped least-squares inverse kinematics for the arm's seven joints.

mink's QP fails on the full scene because of the gripper's coupled finger joints, and the
problem here is small (one site, a fixed orientation, short moves), so a few Newton steps of
damped least squares on a scratch ``MjData`` are enough and never touch the physics state.

Every product, the Cholesky solve and the norms go through MuJoCo's own routines, not NumPy's
BLAS: the solve then gives the same joints, to the last bit, under every BLAS kernel (see
:mod:`recovlm.numerics`), and the physics that follows is the same episode on every machine.
"""

from __future__ import annotations

import mujoco
import numpy as np


def orientation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) that takes ``current`` to ``target`` (3x3 matrices)."""
    rel = np.empty((3, 3))
    mujoco.mju_mulMatMatT(rel, np.ascontiguousarray(target, float),
                          np.ascontiguousarray(current, float))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rel.reshape(-1))
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


class ArmIK:
    """Solves joint positions that put a body at a position and orientation."""

    def __init__(self, model: mujoco.MjModel, body: str, qpos_adr: np.ndarray,
                 dof_adr: np.ndarray, joint_ranges: np.ndarray, damping: float = 1e-3):
        self.model = model
        self.data = mujoco.MjData(model)
        self.body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        self.qpos_adr = qpos_adr
        self.dof_adr = dof_adr
        self.ranges = joint_ranges
        self.damping = damping
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        n = len(dof_adr)
        self._jjt = np.empty((6, 6))
        self._y = np.empty(6)
        self._dq = np.empty(n)

    def solve(self, qpos_full: np.ndarray, target_pos: np.ndarray, target_mat: np.ndarray,
              iterations: int = 100, tol: float = 1e-6) -> tuple[np.ndarray, float]:
        """Return (arm joint positions, final position error in m) starting from ``qpos_full``."""
        d = self.data
        d.qpos[:] = qpos_full
        err_norm = np.inf
        for _ in range(iterations):
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_comPos(self.model, d)
            pos = d.xpos[self.body_id]
            mat = d.xmat[self.body_id].reshape(3, 3)
            err = np.concatenate([target_pos - pos, 0.5 * orientation_error(mat, target_mat)])
            err_norm = mujoco.mju_norm(err[:3])
            if err_norm < tol and mujoco.mju_norm(err[3:]) < 1e-5:
                break
            mujoco.mj_jacBody(self.model, d, self._jacp, self._jacr, self.body_id)
            jac = np.vstack([self._jacp, self._jacr])[:, self.dof_adr]
            # dq = J' (J J' + damping^2 I)^-1 err, through MuJoCo's routines (see the docstring)
            jjt, y, dq = self._jjt, self._y, self._dq
            mujoco.mju_mulMatMatT(jjt, jac, jac)
            jjt[np.diag_indices(6)] += self.damping**2
            mujoco.mju_cholFactor(jjt, 0.0)
            mujoco.mju_cholSolve(y, jjt, err)
            mujoco.mju_mulMatTVec(dq, jac, y)
            step = mujoco.mju_norm(dq)
            if step > 0.2:
                dq *= 0.2 / step
            q = d.qpos[self.qpos_adr] + dq
            lo, hi = self.ranges[:, 0], self.ranges[:, 1]
            limited = hi > lo
            q[limited] = np.clip(q[limited], lo[limited], hi[limited])
            d.qpos[self.qpos_adr] = q
        return d.qpos[self.qpos_adr].copy(), err_norm
