"""Can the robot do it? Inverse kinematics on the robot's own model, and the checks of a dry run.

The kinematics are the robot's (``franky.Model``, which libfranka downloads from the robot,
or franky-sim's FR3), never our MuJoCo Panda: a joint target computed here is one the robot
reaches. The skill is followed sample by sample (every :data:`CHECK_EVERY_S`), each solve
seeded by the previous one, as the controller would move; a sample the solver cannot reach
within :data:`POSITION_TOLERANCE_M`, or only outside the joint limits, or near a singularity
(manipulability below :data:`MIN_MANIPULABILITY`), is refused in one line naming its time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmskills.cell import robot as panda
from tmskills.cell.geometry import quat_to_mat
from tmskills.errors import UserError
from tmskills.skill import Skill

CHECK_EVERY_S = 0.1
POSITION_TOLERANCE_M = 1e-4
ROTATION_TOLERANCE_RAD = 1e-3
MIN_MANIPULABILITY = 1e-3
# Franka's joint limits (the Panda's; an FR3's are a little narrower at joints 1, 4 and 6:
# franky-sim's URDF holds them, a real FR3 enforces them itself).
Q_MIN, Q_MAX = panda.Q_MIN, panda.Q_MAX
LIMIT_MARGIN_RAD = 0.05


class ReachError(UserError):
    """A pose the robot cannot take (out of reach, past a joint limit, singular)."""


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis-angle of R (rad), for the IK's orientation error."""
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    theta = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = np.sin(theta)
    return 0.5 * v if s < 1e-9 else 0.5 * theta / s * v


def solve_ik(model, q_seed, position_m, quat_wxyz, F_T_EE, EE_T_K, iterations: int = 200):
    """Joint positions that put the EE frame at the pose (damped least squares); returns
    (q, position error m, rotation error rad)."""
    import franky

    q = np.array(q_seed, dtype=float)
    Rd = quat_to_mat(np.asarray(quat_wxyz, float))
    err = np.zeros(6)
    for _ in range(iterations):
        T = model.pose(franky.Frame.EndEffector, q, F_T_EE, EE_T_K).matrix
        err[:3] = np.asarray(position_m) - T[:3, 3]
        err[3:] = rotation_vector(Rd @ T[:3, :3].T)
        if np.linalg.norm(err[:3]) < POSITION_TOLERANCE_M * 0.1 and np.linalg.norm(err[3:]) < 1e-5:
            break
        J = model.zero_jacobian(franky.Frame.EndEffector, q, F_T_EE, EE_T_K)
        step = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err)
        q = q + np.clip(step, -0.2, 0.2)
    return q, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))


@dataclass(frozen=True)
class ReachPlan:
    """What a dry run found: the start's joint target and the joint path along the skill."""

    q_start: np.ndarray
    times_s: np.ndarray
    q_path: np.ndarray  # (n, 7) one solve per checked sample
    min_manipulability: float
    min_limit_distance_rad: float

    def describe(self) -> str:
        return (
            f"start q = {np.round(self.q_start, 3).tolist()} rad; {len(self.times_s)} samples "
            f"checked, closest joint limit {self.min_limit_distance_rad:.3f} rad, "
            f"lowest manipulability {self.min_manipulability:.3g}"
        )


def check_reach(model, skill: Skill, q_now, F_T_EE, EE_T_K) -> ReachPlan:
    """Solve the skill's poses from the robot's current joints on; :class:`ReachError` if any
    cannot be taken (module docstring)."""
    import franky

    skill.check_executable()
    rows = np.unique(np.append(np.arange(0, len(skill), max(1, round(CHECK_EVERY_S / skill.dt_s))), len(skill) - 1))
    q, path, manip, margin = np.asarray(q_now, float), [], [], []
    for k in rows:
        q, e_pos, e_rot = solve_ik(model, q, skill.position_m[k], skill.quat[k], F_T_EE, EE_T_K)
        t = skill.time_s[k]
        if e_pos > POSITION_TOLERANCE_M or e_rot > ROTATION_TOLERANCE_RAD:
            raise ReachError(
                f"t = {t:.2f} s: the pose {np.round(skill.position_m[k], 3).tolist()} m is "
                f"out of the robot's reach (IK left {e_pos * 1000:.1f} mm, "
                f"{np.degrees(e_rot):.1f} deg)"
            )
        distance = np.minimum(q - Q_MIN, Q_MAX - q)
        if distance.min() < LIMIT_MARGIN_RAD:
            j = int(np.argmin(distance))
            raise ReachError(
                f"t = {t:.2f} s: joint {j + 1} at {q[j]:.3f} rad, within "
                f"{LIMIT_MARGIN_RAD} rad of its limit [{Q_MIN[j]}, {Q_MAX[j]}]"
            )
        J = model.zero_jacobian(franky.Frame.EndEffector, q, F_T_EE, EE_T_K)
        w = float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
        if w < MIN_MANIPULABILITY:
            raise ReachError(f"t = {t:.2f} s: near a singularity (manipulability {w:.2g})")
        path.append(q.copy())
        manip.append(w)
        margin.append(float(distance.min()))
    return ReachPlan(
        q_start=path[0],
        times_s=skill.time_s[rows],
        q_path=np.array(path),
        min_manipulability=min(manip),
        min_limit_distance_rad=min(margin),
    )
