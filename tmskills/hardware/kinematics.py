"""The Franka's forward kinematics and zero Jacobian from q, compiled for the 1 kHz callback.

franky's model gives the same (``Model.pose``, ``Model.zero_jacobian``), but each call from the
robot callback is a Python-to-C crossing (~12 µs median, 30 µs p99 for the Jacobian); computed
here they are part of the callback's one compiled call. The chain is Franka's published
kinematics (Craig's modified DH convention, ``T(i-1 -> i) = Rx(alpha) Tx(a) Rz(q_i) Tz(d)``;
the same for the Panda and the FR3), from the base to the flange; the flange-to-EE transform
``F_T_EE`` (the end effector set in Desk plus ``set_ee``) is the robot's, read once per run.

Another arm, or an end effector the robot's model knows in another way, would make these
differ from the robot's own model, so a run first compares both at the robot's current joints
(:func:`check_against_model`) and refuses to start if they differ by more than
:data:`POSITION_TOL_M` / :data:`ROTATION_TOL`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tmskills.errors import UserError

# Franka's DH table (Craig): a_{i-1} (m), d_i (m), alpha_{i-1} (rad) of joints 1..7, then the
# flange (a fixed joint). Source: Franka's FCI documentation, "control parameters"
# (frankaemika/docs, control_parameters.rst), the same for Panda (FER) and FR3.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0])
N_JOINTS = 7

# How far franky's model may be from ours before a run refuses: the robot's state is single
# precision on franky-sim (~1e-7); a wrong end effector is millimetres off.
POSITION_TOL_M = 1e-5
ROTATION_TOL = 1e-5  # on rotation-matrix and Jacobian entries (unitless / m)


@njit(cache=True)
def workspace():
    """Scratch for :func:`ee_pose_and_jacobian`: each joint's z axis and origin (base frame)."""
    return np.empty((N_JOINTS, 3)), np.empty((N_JOINTS, 3)), np.empty((4, 4)), np.empty((4, 4))


@njit(cache=True, inline="always")
def _chain_step(T, a, d, ca, sa, ct, st, out):
    """out = T @ Rx(alpha) Tx(a) Rz(theta) Tz(d) (alpha, theta as cosines and sines)."""
    # The DH link transform, its rows (R | p):
    #   [ ct,      -st,      0,    a       ]
    #   [ st ca,    ct ca,  -sa,  -sa d    ]
    #   [ st sa,    ct sa,   ca,   ca d    ]
    for r in range(3):
        t0, t1, t2 = T[r, 0], T[r, 1], T[r, 2]
        out[r, 0] = t0 * ct + t1 * st * ca + t2 * st * sa
        out[r, 1] = -t0 * st + t1 * ct * ca + t2 * ct * sa
        out[r, 2] = -t1 * sa + t2 * ca
        out[r, 3] = t0 * a - t1 * sa * d + t2 * ca * d + T[r, 3]


@njit(cache=True, inline="always")
def ee_pose_and_jacobian(q, F_T_EE, kin, pos, R, J):
    """The EE's position ``pos`` (3), rotation ``R`` (3 x 3) and zero Jacobian ``J`` (6 x 7:
    linear rows, then angular; base frame, at the EE) at joints ``q``, ``F_T_EE`` (4 x 4) the
    flange-to-EE transform. ``kin`` comes from :func:`workspace`."""
    axes, origins, T, U = kin
    for r in range(4):
        for c in range(4):
            T[r, c] = 1.0 if r == c else 0.0
    for i in range(N_JOINTS + 1):
        theta = q[i] if i < N_JOINTS else 0.0
        _chain_step(T, DH_A[i], DH_D[i], np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i]), np.cos(theta), np.sin(theta), U)
        T, U = U, T
        if i < N_JOINTS:
            for r in range(3):
                axes[i, r] = T[r, 2]
                origins[i, r] = T[r, 3]
    for r in range(3):  # O_T_EE = O_T_F @ F_T_EE
        for c in range(3):
            R[r, c] = T[r, 0] * F_T_EE[0, c] + T[r, 1] * F_T_EE[1, c] + T[r, 2] * F_T_EE[2, c]
        pos[r] = T[r, 0] * F_T_EE[0, 3] + T[r, 1] * F_T_EE[1, 3] + T[r, 2] * F_T_EE[2, 3] + T[r, 3]
    for i in range(N_JOINTS):  # revolute: v = z x (p - o), w = z
        z0, z1, z2 = axes[i, 0], axes[i, 1], axes[i, 2]
        d0, d1, d2 = pos[0] - origins[i, 0], pos[1] - origins[i, 1], pos[2] - origins[i, 2]
        J[0, i] = z1 * d2 - z2 * d1
        J[1, i] = z2 * d0 - z0 * d2
        J[2, i] = z0 * d1 - z1 * d0
        J[3, i] = z0
        J[4, i] = z1
        J[5, i] = z2


def ee_pose(q, F_T_EE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos, R, J) at ``q`` (for checks and tests; the callback calls the compiled function)."""
    pos, R, J = np.zeros(3), np.zeros((3, 3)), np.zeros((6, N_JOINTS))
    ee_pose_and_jacobian(
        np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(F_T_EE, dtype=float), workspace(), pos, R, J
    )
    return pos, R, J


def model_difference(model, q, F_T_EE, EE_T_K) -> tuple[float, float, float]:
    """Largest difference of (position m, rotation entry, Jacobian entry) between ours and
    franky's model (``Frame.EndEffector``) at joints ``q``; the transforms are franky ``Affine``."""
    import franky

    pos, R, J = ee_pose(q, F_T_EE.matrix)
    q = np.asarray(q, dtype=float)
    T = np.asarray(model.pose(franky.Frame.EndEffector, q, F_T_EE, EE_T_K).matrix)
    J_model = np.asarray(model.zero_jacobian(franky.Frame.EndEffector, q, F_T_EE, EE_T_K))
    return (float(np.abs(pos - T[:3, 3]).max()), float(np.abs(R - T[:3, :3]).max()), float(np.abs(J - J_model).max()))


def check_against_model(model, state) -> np.ndarray:
    """``F_T_EE`` (4 x 4) of the robot's state, once our kinematics match franky's model (pose
    and zero Jacobian of ``Frame.EndEffector`` at the state's joints, ``F_T_EE`` and ``EE_T_K``);
    else a one-line :class:`UserError`. Not against the state's ``O_T_EE``: franky-sim's lags
    its ``q`` (0.2 mm, 0.002 rad at the torque loop's start) and ignores ``set_ee`` (30 mm)."""
    dp, dr, dj = model_difference(model, state.q, state.F_T_EE, state.EE_T_K)
    if dp > POSITION_TOL_M or dr > ROTATION_TOL or dj > ROTATION_TOL:
        raise UserError(
            f"the robot's model differs from Franka's published kinematics (EE position "
            f"{dp * 1000:.3g} mm, rotation {dr:.2g}, Jacobian {dj:.2g}): is this a Panda "
            f"or an FR3? not starting"
        )
    return np.ascontiguousarray(state.F_T_EE.matrix, dtype=float)
