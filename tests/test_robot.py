"""Our Panda against the published numbers: kinematics and gravity from the DH table by hand."""

import numpy as np
import pytest

from tmskills.cell.robot import arm_dynamics

# Franka's kinematic chain (Craig / modified DH): a, d, alpha per joint, then the flange.
DH = [
    (0, 0.333, 0),
    (0, 0, -np.pi / 2),
    (0, 0.316, np.pi / 2),
    (0.0825, 0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0, 0, np.pi / 2),
    (0.088, 0, np.pi / 2),
]
FLANGE_D = 0.107
# Gaz et al. 2019: mass (kg) and COM (m, link frame) of links 1..7.
MASS = [4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522]
COM = [
    (0.003875, 0.002081, -0.04762),
    (-0.003141, -0.02872, 0.003495),
    (0.027518, 0.039252, -0.066502),
    (-0.05317, 0.104419, 0.027454),
    (-0.011953, 0.041065, -0.038437),
    (0.060149, -0.014117, -0.010517),
    (0.010517, -0.004252, 0.061597),
]
G = 9.81

POSES = {
    "zero": np.zeros(7),
    "menagerie_home": np.array([0, 0, 0, -1.57079, 0, 1.57079, -0.7853]),
    "libfranka_start": np.array([0, -np.pi / 4, 0, -3 * np.pi / 4, 0, np.pi / 2, np.pi / 4]),
    "arbitrary": np.array([0.3, -0.5, 0.4, -2.0, 0.6, 1.8, -0.4]),
}
# Published forward-kinematics check values of the flange (Franka datasheet, derived).
FLANGE_REFERENCE = {
    "zero": (0.088, 0.0, 0.926),
    "menagerie_home": (0.5545, 0.0, 0.6245),
    "libfranka_start": (0.30689, 0.0, 0.59028),
}


def _dh_frames(q):
    """World frames of link1..link7 and the flange from the DH table."""
    T = np.eye(4)
    frames = []
    for (a, d, alpha), theta in zip(DH, q):
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        Tx = np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]])
        Tz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, d], [0, 0, 0, 1]])
        T = T @ Tx @ Tz
        frames.append(T)
    flange = T @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, FLANGE_D], [0, 0, 0, 1]])
    return frames, flange


def _dh_gravity_torque(q):
    """Torque that holds the arm still: sum of each link's weight moment about each joint axis."""
    frames, _ = _dh_frames(q)
    coms = [T[:3, :3] @ np.array(c) + T[:3, 3] for T, c in zip(frames, COM)]
    tau = np.zeros(7)
    for j, Tj in enumerate(frames):
        z, o = Tj[:3, 2], Tj[:3, 3]
        for i in range(j, 7):
            tau[j] += np.cross(z, coms[i] - o) @ np.array([0, 0, MASS[i] * G])
    return tau


@pytest.mark.parametrize("name", sorted(FLANGE_REFERENCE))
def test_flange_position_matches_published_values(name):
    """The flange lands where Franka's datasheet says, to 0.1 mm."""
    dyn = arm_dynamics(POSES[name])
    np.testing.assert_allclose(dyn["flange_pos"], FLANGE_REFERENCE[name], atol=1e-4)


@pytest.mark.parametrize("name", sorted(POSES))
def test_kinematics_match_the_dh_table(name):
    """Position and orientation of the flange agree with Craig-DH kinematics at any pose."""
    _, flange = _dh_frames(POSES[name])
    dyn = arm_dynamics(POSES[name])
    np.testing.assert_allclose(dyn["flange_pos"], flange[:3, 3], atol=1e-9)
    np.testing.assert_allclose(dyn["flange_rot"], flange[:3, :3], atol=1e-9)


@pytest.mark.parametrize("name", sorted(POSES))
def test_gravity_torque_matches_the_published_masses(name):
    """Holding torques equal the weight moments of Gaz et al.'s masses and centres of mass."""
    dyn = arm_dynamics(POSES[name])
    np.testing.assert_allclose(dyn["gravity_torque"], _dh_gravity_torque(POSES[name]), atol=1e-6)


def test_home_gravity_torque_reference_values():
    """Reference numbers (computed once from the published masses by the DH code above)."""
    tau = arm_dynamics(POSES["menagerie_home"])["gravity_torque"]
    np.testing.assert_allclose(tau, [0.0, -25.222, 0.0, 18.530, 0.741, 1.650, 0.0], atol=2e-3)


def test_mass_matrix_is_symmetric_positive_definite_and_includes_rotor_inertia():
    """M(q) is a valid inertia matrix; every diagonal entry includes the 0.1 kg m^2 armature."""
    M = arm_dynamics(POSES["arbitrary"])["mass_matrix"]
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    assert np.all(np.diag(M) > 0.1)


def test_the_tool_adds_its_weight_to_the_wrist_torques():
    """With the 0.78 kg tool the holding torque of the shoulder grows; without it, it does not."""
    q = POSES["menagerie_home"]
    bare, tooled = arm_dynamics(q), arm_dynamics(q, with_tool=True)
    np.testing.assert_allclose(bare["flange_pos"], tooled["flange_pos"], atol=1e-12)
    assert abs(tooled["gravity_torque"][1]) > abs(bare["gravity_torque"][1]) + 1.0


def test_bad_joint_vector_is_rejected():
    with pytest.raises(ValueError, match="7 finite"):
        arm_dynamics(np.zeros(6))
