"""A stroke's or a transit's joint motion, checked before it runs.

:meth:`tmskills.skill.Skill.check_executable` is Cartesian (speed, turn rate, reach, floor). A
skill inside those limits can still ask the arm for more than its joints allow: near the edge
of its reach or a wrist singularity a slow Cartesian motion is a fast joint motion, and a turn
about the tool axis is joint 7's alone. In the simulator such a skill ends the episode on the
Panda's velocity fault mid-job ("a joint moved faster than the Panda's velocity limit"); on a
robot it is a reflex. So before a stroke or a transit runs, :class:`JointCheck` follows its
poses with the arm's inverse kinematics (the damped least squares of
:mod:`tmskills.cell.ik`, warm-started from the pose before, the null space pulled toward the
controller's posture as the controller pulls it) every ``SAMPLE_S`` and refuses, as a
:class:`tmskills.skill.SkillError` naming the sample, a pose it cannot reach within the joint
limits, a joint within ``LIMIT_MARGIN_RAD`` of its range, or a joint turning faster than
``SPEED_FRACTION`` of its velocity limit (the rest is the impedance controller's room to lag
and catch up). The job treats that refusal as every other (:meth:`AreaJob._refuse`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from tmskills import mujoco_c as mjc
from tmskills.cell import robot
from tmskills.cell.ik import N_ARM, _damped_least_squares
from tmskills.cell.scene import Cell
from tmskills.skill import Skill, SkillError

SAMPLE_S = 0.05  # a pose every 50 ms: a min-jerk transit's joint speed peaks over ~0.2 s
SPEED_FRACTION = 0.8  # of the Panda's joint velocity limits (robot.DQ_MAX)
LIMIT_MARGIN_RAD = 0.05  # as the robot's dry run (tmskills.hardware.reach)
RESIDUAL_M = 2e-3  # an IK pose farther than this from the skill's is out of the arm's reach
FIRST_ITERATIONS = 200  # from the arm's pose to the skill's first one
NEXT_ITERATIONS = 30  # from one sample to the next, warm-started


class JointCheck:
    """The arm's joint path along a skill (:meth:`follow`), for ``cell``'s Panda."""

    def __init__(self, cell: Cell, posture: np.ndarray):
        if list(cell.arm_qpos) != list(range(N_ARM)) or list(cell.arm_dofs) != list(range(N_ARM)):
            raise RuntimeError("the joint check expects the arm's joints first in the model")
        self.cell, self.posture = cell, np.asarray(posture, float).copy()
        self._data = mujoco.MjData(cell.model)
        self._jac = np.zeros((6, cell.model.nv))
        self._err = np.zeros(6)
        self._rot = np.zeros(9)
        self.dq_max = SPEED_FRACTION * robot.DQ_MAX

    def _solve(self, pos, quat, q: np.ndarray, iterations: int) -> float:
        """Move ``q`` (in place) to the pose; returns the residual (m / rad)."""
        mujoco.mju_quat2Mat(self._rot, np.asarray(quat, float))
        m, d = self.cell.model, self._data
        _damped_least_squares(
            mjc.FUNCTIONS,
            m._address,
            d._address,
            d.qpos,
            d.site_xpos,
            d.site_xmat,
            self._jac,
            int(self.cell.tcp_site),
            np.asarray(pos, float),
            self._rot.reshape(3, 3),
            self.posture,
            q,
            robot.Q_MIN + 1e-3,
            robot.Q_MAX - 1e-3,
            int(iterations),
            1e-9,
            self._err,
        )
        return float(np.linalg.norm(self._err))

    def follow(self, skill: Skill, q_from: np.ndarray) -> np.ndarray:
        """The joints at the skill's end, from the arm at ``q_from``; raises :class:`SkillError`
        (with the sample's row) where the arm would leave its joint limits or outrun them."""
        every = max(int(round(SAMPLE_S / skill.dt_s)), 1)
        rows = list(range(0, len(skill), every))
        if rows[-1] != len(skill) - 1:
            rows.append(len(skill) - 1)
        q = np.asarray(q_from, float).copy()
        low, high = robot.Q_MIN + LIMIT_MARGIN_RAD, robot.Q_MAX - LIMIT_MARGIN_RAD
        previous, t_prev = None, 0.0
        for k in rows:
            residual = self._solve(
                skill.position_m[k], skill.quat[k], q, FIRST_ITERATIONS if previous is None else NEXT_ITERATIONS
            )
            t = float(skill.time_s[k])
            if residual > RESIDUAL_M:
                raise SkillError(
                    f"at {t:.2f} s the pose is out of the arm's reach within its joint limits "
                    f"(inverse kinematics {1e3 * residual:.1f} mm off)",
                    k,
                )
            out = (q < low) | (q > high)
            if out.any():
                j = int(np.argmax(out))
                raise SkillError(
                    f"at {t:.2f} s joint {j + 1} would stand at {q[j]:.3f} rad, within "
                    f"{LIMIT_MARGIN_RAD} rad of its limit ({robot.Q_MIN[j]:g}..{robot.Q_MAX[j]:g} rad)",
                    k,
                )
            if previous is not None:
                speed = np.abs(q - previous) / max(t - t_prev, 1e-9)
                fast = speed > self.dq_max
                if fast.any():
                    j = int(np.argmax(fast))
                    raise SkillError(
                        f"at {t:.2f} s joint {j + 1} would turn at {speed[j]:.2f} rad/s, beyond "
                        f"{100 * SPEED_FRACTION:g} % of the Panda's {robot.DQ_MAX[j]:g} rad/s limit",
                        k,
                    )
            previous, t_prev = q.copy(), t
        return q
