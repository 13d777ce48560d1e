"""Inverse kinematics for the start of a skill: put the pad at a pose, keep the elbow."""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

from tmskills import mujoco_c as mjc
from tmskills.cell import linalg, robot
from tmskills.cell.linalg import cholesky_factor, cholesky_substitute
from tmskills.cell.scene import Cell

N_ARM = 7  # the arm's joints come first in qpos and qvel (UficController checks)


def solve_ik(
    cell: Cell,
    pos: np.ndarray,
    quat: np.ndarray,
    q_start: np.ndarray | None = None,
    iterations: int = 200,
    tol: float = 1e-6,
) -> tuple[np.ndarray, float]:
    """Joint angles placing the TCP at ``pos``/``quat``; returns (q, residual in m/rad).

    Damped least squares with a pull towards ``q_start`` (default: the home pose) in
    the null space, so nearby targets give nearby, elbow-up solutions. Compiled
    (:func:`_damped_least_squares`), in the arithmetic order of :mod:`tmskills.cell.linalg`'s
    products and solves: the start pose must not depend on the BLAS kernel of the machine,
    and a reset must not spend 30 ms in it (the pull keeps the residual above ``tol``, so it
    usually runs all ``iterations``).
    """
    model = cell.model
    if list(cell.arm_qpos) != list(range(N_ARM)) or list(cell.arm_dofs) != list(range(N_ARM)):
        raise RuntimeError("the compiled IK expects the arm's joints first in the model")
    data = mujoco.MjData(model)
    q0 = robot.HOME_Q.copy() if q_start is None else np.asarray(q_start, float).copy()
    target_rot = np.zeros(9)
    mujoco.mju_quat2Mat(target_rot, np.asarray(quat, float))
    q = q0.copy()
    err = np.zeros(6)
    _damped_least_squares(
        mjc.FUNCTIONS,
        model._address,
        data._address,
        data.qpos,
        data.site_xpos,
        data.site_xmat,
        np.zeros((6, model.nv)),
        int(cell.tcp_site),
        np.asarray(pos, float),
        target_rot.reshape(3, 3),
        q0,
        q,
        robot.Q_MIN + 1e-3,
        robot.Q_MAX - 1e-3,
        int(iterations),
        float(tol),
        err,
    )
    return q, float(linalg.norm(err))


@njit(cache=True, nogil=True)
def _damped_least_squares(
    fns,
    model_ptr,
    data_ptr,
    qpos,
    site_xpos,
    site_xmat,
    jac,
    site,
    pos,
    target_rot,
    q0,
    q,
    q_low,
    q_high,
    iterations,
    tol,
    err,
):
    """:func:`solve_ik`'s iterations on ``q`` in place; ``err`` ends as the last error.

    Every sum runs in the order numpy's pairwise sum takes for fewer than 8 terms (one after
    the other), every product is rounded before it is added: the bits of the numpy version.
    """
    n = N_ARM
    JJt = np.empty((6, 6))
    y = np.empty(6)
    Y = np.empty((n, 6))  # Y[j] solves JJt y = J[:, j]
    col = np.empty(6)
    dq = np.empty(n)
    pull = np.empty(n)
    null = np.empty((n, n))
    for _ in range(iterations):
        for i in range(n):
            qpos[i] = q[i]
        mjc.mj_kinematics(fns, model_ptr, data_ptr)
        mjc.mj_comPos(fns, model_ptr, data_ptr)
        for i in range(3):
            err[i] = pos[i] - site_xpos[site, i]
        rot = site_xmat[site].reshape(3, 3)
        e = np.empty((3, 3))  # target_rot @ rot.T
        for i in range(3):
            for j in range(3):
                s = 0.0
                for k in range(3):
                    s += target_rot[i, k] * rot[j, k]
                e[i, j] = s
        err[3] = 0.5 * (e[2, 1] - e[1, 2])
        err[4] = 0.5 * (e[0, 2] - e[2, 0])
        err[5] = 0.5 * (e[1, 0] - e[0, 1])
        s = 0.0
        for i in range(6):
            s += err[i] * err[i]
        if np.sqrt(s) < tol:
            break
        mjc.mj_jacSite(fns, model_ptr, data_ptr, jac.ctypes.data, jac[3:].ctypes.data, site)
        for i in range(6):  # J J^T + 1e-4 I
            for j in range(6):
                s = 0.0
                for k in range(n):
                    s += jac[i, k] * jac[j, k]
                JJt[i, j] = s + 1e-4 * (1.0 if i == j else 0.0)
        cholesky_factor(JJt)
        cholesky_substitute(JJt, err, y)
        for j in range(n):
            for i in range(6):
                col[i] = jac[i, j]
            cholesky_substitute(JJt, col, Y[j])
        for i in range(n):  # dq = J^T y
            s = 0.0
            for k in range(6):
                s += jac[k, i] * y[k]
            dq[i] = s
        for i in range(n):  # null = I - J^T Y^T
            for j in range(n):
                s = 0.0
                for k in range(6):
                    s += jac[k, i] * Y[j, k]
                null[i, j] = (1.0 if i == j else 0.0) - s
        for i in range(n):
            pull[i] = 0.1 * (q0[i] - q[i])
        for i in range(n):  # dq += null @ pull; q = clip(q + dq)
            s = 0.0
            for k in range(n):
                s += null[i, k] * pull[k]
            dq[i] = dq[i] + s
            q[i] = min(max(q[i] + dq[i], q_low[i]), q_high[i])
