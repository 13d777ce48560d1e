"""Inverse kinematics for the start of a skill: put the pad at a pose, keep the elbow."""

from __future__ import annotations

import mujoco
import numpy as np

from tmskills.cell import linalg, robot
from tmskills.cell.scene import Cell


def solve_ik(cell: Cell, pos: np.ndarray, quat: np.ndarray, q_start: np.ndarray | None = None,
             iterations: int = 200, tol: float = 1e-6) -> tuple[np.ndarray, float]:
    """Joint angles placing the TCP at ``pos``/``quat``; returns (q, residual in m/rad).

    Damped least squares with a pull towards ``q_start`` (default: the home pose) in
    the null space, so nearby targets give nearby, elbow-up solutions. The products and
    solves are :mod:`tmskills.cell.linalg`'s: the start pose must not depend on the BLAS
    kernel of the machine.
    """
    model = cell.model
    data = mujoco.MjData(model)
    q0 = robot.HOME_Q.copy() if q_start is None else np.asarray(q_start, float).copy()
    q = q0.copy()
    target_rot = np.zeros(9)
    mujoco.mju_quat2Mat(target_rot, np.asarray(quat, float))
    target_rot = target_rot.reshape(3, 3)
    jac = np.zeros((6, model.nv))
    err = np.zeros(6)
    for _ in range(iterations):
        data.qpos[cell.arm_qpos] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err[:3] = np.asarray(pos) - data.site_xpos[cell.tcp_site]
        rot = data.site_xmat[cell.tcp_site].reshape(3, 3)
        e_rot = linalg.matmul(target_rot, rot.T)
        err[3:] = 0.5 * np.array([e_rot[2, 1] - e_rot[1, 2], e_rot[0, 2] - e_rot[2, 0],
                                  e_rot[1, 0] - e_rot[0, 1]])
        if linalg.norm(err) < tol:
            break
        mujoco.mj_jacSite(model, data, jac[:3], jac[3:], cell.tcp_site)
        J = jac[:, cell.arm_dofs]
        JJt = linalg.matmul(J, J.T) + 1e-4 * np.eye(6)
        dq = linalg.matmul(J.T, linalg.solve_spd(JJt, err))
        null = np.eye(7) - linalg.matmul(J.T, linalg.solve_spd(JJt, J))
        dq += linalg.matmul(null, 0.1 * (q0 - q))
        q = np.clip(q + dq, robot.Q_MIN + 1e-3, robot.Q_MAX - 1e-3)
    return q, float(linalg.norm(err))
