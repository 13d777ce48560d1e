"""The start pose's IK, compiled: the bits of the numpy formulation it replaced."""

import mujoco
import numpy as np

from tmskills.cell import linalg, robot
from tmskills.cell.ik import solve_ik
from tmskills.envs.wiping import WipingEnv


def numpy_ik(cell, pos, quat, q_start=None, iterations=200, tol=1e-6):
    """The Python version (tmskills/cell/ik.py before it was compiled), as the reference."""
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
        err[3:] = 0.5 * np.array([e_rot[2, 1] - e_rot[1, 2], e_rot[0, 2] - e_rot[2, 0], e_rot[1, 0] - e_rot[0, 1]])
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


def test_the_compiled_ik_gives_the_bits_of_the_numpy_one():
    """Targets near the surfaces (reachable), far away (not: residual > 1e-3), from the home
    pose and from another start, with few and many iterations: the same q to the bit."""
    cell = WipingEnv(surface="curved").cell
    rng = np.random.default_rng(0)
    centre = np.array([0.52, 0.0, 0.32])
    for k in range(12):
        pos = centre + rng.uniform(-0.15, 0.15, 3) * (1.0 if k < 9 else 8.0)
        quat = rng.normal(size=4) if k % 3 else np.array([0.0, 1.0, 0.0, 0.0])
        quat /= np.linalg.norm(quat)
        q_start = None if k % 2 else robot.HOME_Q + rng.uniform(-0.3, 0.3, 7)
        iterations = 200 if k % 4 else 7
        ours, residual = solve_ik(cell, pos, quat, q_start=q_start, iterations=iterations)
        theirs, their_residual = numpy_ik(cell, pos, quat, q_start=q_start, iterations=iterations)
        assert ours.tobytes() == theirs.tobytes() and residual == their_residual, k
    assert residual > 1e-3  # the last targets are out of reach
