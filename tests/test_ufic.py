"""The compiled loop's helpers, one by one, against independent references (numpy, MuJoCo)."""

import mujoco
import numpy as np
import pytest

from tmskills.control import ufic
from tmskills.envs.wiping import WipingEnv


def _rotation(rotvec) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    q = np.array([1.0, 0, 0, 0])
    if angle > 0:
        mujoco.mju_axisAngle2Quat(q, np.asarray(rotvec) / angle, angle)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


def _reference_rotation_error(R, Rd) -> np.ndarray:
    """MuJoCo's log map of R Rd^T: quaternion, then axis * angle (shortest way round)."""
    q, w = np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(q, (R @ Rd.T).flatten())
    mujoco.mju_quat2Vel(w, q, 1.0)
    return w


def _rotation_error(R, Rd) -> np.ndarray:
    out = np.zeros(3)
    ufic._rotation_error(np.ascontiguousarray(R), np.ascontiguousarray(Rd), np.zeros((3, 3)), out)
    return out


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-4, 0.1, 1.0, 2.5, 3.0, np.pi - 1e-3])
def test_rotation_error_is_the_rotation_vector_from_rd_to_r(angle):
    rng = np.random.default_rng(int(angle * 1000))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    Rd = _rotation(rng.normal(size=3))
    R = _rotation(angle * axis) @ Rd
    got = _rotation_error(R, Rd)
    # Near pi, arccos of the trace loses digits: ~3e-10 rad at 1 mrad short of pi.
    tol = 1e-14 if angle < 3.0 else 1e-9
    np.testing.assert_allclose(got, angle * axis, rtol=0, atol=tol)
    np.testing.assert_allclose(got, _reference_rotation_error(R, Rd), rtol=0, atol=tol)


def test_rotation_error_of_identical_frames_is_exactly_zero():
    Rd = _rotation([0.3, -1.2, 0.7])
    assert np.array_equal(_rotation_error(Rd, Rd), np.zeros(3))


@pytest.mark.xfail(
    strict=True,
    reason="known limit, left as is: within ~1e-6 rad of pi the trace "
    "formula loses the axis (at pi it returns ~0); the loop's pose errors are mrad",
)
def test_rotation_error_at_pi():
    axis = np.array([0.0, 0.6, 0.8])
    R = _rotation((np.pi - 1e-7) * axis)
    np.testing.assert_allclose(_rotation_error(R, np.eye(3)), (np.pi - 1e-7) * axis, atol=1e-6)


@pytest.fixture(scope="module")
def sliding_cell():
    """A real Jacobian: the cell in sliding contact on the plane, away from singularities."""
    env = WipingEnv("planar", 0.4)
    env.reset(seed=0)
    for _ in range(50):
        env.step(np.array([0, 0.0005, 0, 0, 0, 0, 0, 0.0]))
    m, d = env.model, env.data
    jac = np.zeros((6, m.nv))
    mujoco.mj_jacSite(m, d, jac[:3], jac[3:], env.cell.tcp_site)
    yield env, np.ascontiguousarray(jac[:, :7])
    env.close()


def test_posture_torque_exerts_no_task_space_wrench(sliding_cell):
    """J tau_null = lambda (J J^T + lambda I)^-1 J tau_0: zero but for the 1e-6 regularisation."""
    env, J = sliding_cell
    rng = np.random.default_rng(0)
    q = env.data.qpos[:7] + rng.uniform(-0.3, 0.3, 7)  # far from the posture: a large tau_0
    qd = rng.uniform(-0.5, 0.5, 7)
    params, q0 = env.controller.params, env.controller.q_posture
    t0, tau = np.zeros(7), np.zeros(7)
    ufic._nullspace_torque(J, q, qd, q0, params, t0, np.zeros(6), np.zeros((6, 6)), np.zeros(6), tau)
    expected_t0 = -params[ufic.P_KNS] * (q - q0) - params[ufic.P_DNS] * qd
    np.testing.assert_allclose(t0, expected_t0, rtol=1e-15)
    JJt = J @ J.T + 1e-6 * np.eye(6)
    np.testing.assert_allclose(J @ tau, 1e-6 * np.linalg.solve(JJt, J @ t0), rtol=1e-5, atol=1e-12)
    assert np.linalg.norm(J @ tau) < 1e-5 * np.linalg.norm(J @ t0)
    assert np.linalg.norm(tau) > 0.1 * np.linalg.norm(t0)  # the posture torque is not cancelled
