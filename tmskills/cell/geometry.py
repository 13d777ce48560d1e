"""Small rotation helpers shared by the environment and the planner (quaternions are w, x, y, z)."""

from __future__ import annotations

import mujoco
import numpy as np

from tmskills.cell import linalg

WORLD_FORWARD = np.array([1.0, 0.0, 0.0])  # away from the robot base


def tool_rotation(normal: np.ndarray, forward: np.ndarray = WORLD_FORWARD) -> np.ndarray:
    """Tool frame (3x3, columns x y z) whose z points *into* a surface with outward ``normal``.

    The tool's x axis is ``forward`` projected onto the surface plane, which keeps the
    Panda's seventh joint near its middle for the wiping cell's surfaces.
    """
    z = -np.asarray(normal, float) / linalg.norm(normal)
    x = np.asarray(forward, float) - linalg.dot(forward, z) * z
    x /= linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    angle = float(linalg.norm(r))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(r, float) / angle, angle)
    return q


def unwrap_quats(quat: np.ndarray) -> np.ndarray:
    """A copy of (N, 4) quaternions with consecutive ones in one hemisphere.

    q and -q are the same rotation; interpolating or differencing between neighbours must
    not take the long way round.
    """
    quat = np.array(quat, dtype=float)
    sign = np.cumprod(np.where(np.sum(quat[1:] * quat[:-1], axis=1) < 0, -1.0, 1.0))
    quat[1:] *= sign[:, None]
    return quat


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, np.asarray(a, float), np.asarray(b, float))
    return q
