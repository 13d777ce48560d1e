"""The robot callback's tick as one compiled call: kinematics, force, controller, records.

Each Python-to-C crossing in the 1 kHz callback costs microseconds, tens of them at the tail
(franky's Jacobian alone ~12 µs median, ~30 µs p99; see docs/franka.md), so everything that
needs no Python happens in :func:`robot_tick`: the EE pose and Jacobian from q
(:mod:`tmskills.hardware.kinematics`), the tool-frame wrench, :func:`ufic.control_tick` (the
simulation's own controller), the finite check, :func:`ufic.record_tick`, the per-period sums,
the step record's row at a period's end, missed-tick counting, the run's limits (below) and
the end of the run. What is left to Python is reading franky's state into arrays, the force source, ``set_torque``, and
once per period the budget's injection (a Python object, maybe a learned schedule).

**Limits** (a few comparisons a tick; :class:`tmskills.hardware.franka.RunLimits` sets them,
0 turns one off), each a fault that ends the run at once (:data:`FAULT`, its code in
``c[C_FAULT]``): the force the pad exerts above ``c[C_FORCE_MAX]`` for :data:`FORCE_TICKS`
ticks in a row (:data:`F_FORCE`); for a pressing skill (f_d > 0), the TCP more than
``c[C_DEPTH_MAX]`` beyond the planned surface along the tool axis (:data:`F_DEEP`) or, in
contact during the contact phase, more than that short of it (:data:`F_SHORT`), both from a
wrong EE frame (``--ee-offset``); and no contact by tick ``c[C_CONTACT_BY]``
(:data:`F_NO_CONTACT`). "The planned surface" is the reference at the tick, or before the
contact phase the reference where it begins (the plan's first surface point).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tmskills import schema
from tmskills.cell import linalg
from tmskills.control import tank, ufic
from tmskills.hardware import kinematics
from tmskills.limits import CONTROL_PERIOD_S, PHYSICS_TICK_S

TICKS_PER_PERIOD = round(CONTROL_PERIOD_S / PHYSICS_TICK_S)

# The step record's row: the tank's columns (schema.TANK, in order), then pose, twist, wrench
# and controller wrench as the executor's trace holds them (R: 9, row-major; quaternions later).
R_TANK = 0
R_POS = len(schema.TANK)
R_ROT = R_POS + 3
R_TWIST = R_ROT + 9
R_WRENCH = R_TWIST + 6
R_FCNTR = R_WRENCH + 6
N_ROW = R_FCNTR + 6
_POWER, _DRAWN, _INJECTED, _TANK, _FORCE, _CONTACT, _VALVE = (
    R_TANK + schema.TANK.index(c)
    for c in ("power_w", "energy_drawn_j", "energy_injected_j", "tank_energy_j", "normal_force_n", "contact", "valve")
)

# The run's counters (one float array, so the call takes one argument for all of them).
C_TICK, C_ROW, C_DRAWN, C_FN_SUM, C_N, C_INJECT, C_PREV_MS, C_MISSED, C_HALTED_TICK = range(9)
C_LAST_TICK, C_BRAKE_TICKS, C_FORCE_IN_BASE = 9, 10, 11
# The limits (module docstring) and what they saw: the force limit (N), the depth limit (m),
# the tick the contact phase begins and the tick by which contact must have come (0: off),
# ticks over the force limit in a row, the fault's code, value and tick, the largest force.
C_FORCE_MAX, C_DEPTH_MAX, C_CONTACT_TICK, C_CONTACT_BY = 12, 13, 14, 15
C_OVER, C_FAULT, C_FAULT_VALUE, C_FAULT_TICK, C_PEAK_N = 16, 17, 18, 19, 20
N_COUNTERS = 21
FORCE_TICKS = 3  # ticks in a row above the force limit that make a fault (3 ms)
F_FORCE, F_DEEP, F_SHORT, F_NO_CONTACT = 1, 2, 3, 4

# What robot_tick returns (bits): a period ended (ask the budget), the run is over, and a
# non-finite torque (nothing to send: a fault), a limit's fault (the torque is zero: the robot
# holds the arm against gravity until the stop).
PERIOD_END, DONE, NON_FINITE, FAULT = 1, 2, 4, 8


def counters(
    last_tick: int,
    brake_ticks: int,
    force_in_base: bool,
    *,
    force_max_n: float = 0.0,
    depth_max_m: float = 0.0,
    contact_tick: int = 0,
    contact_by_tick: int = 0,
) -> np.ndarray:
    c = np.zeros(N_COUNTERS)
    c[C_PREV_MS], c[C_HALTED_TICK], c[C_FAULT_TICK] = -1.0, -1.0, -1.0
    c[C_LAST_TICK], c[C_BRAKE_TICKS], c[C_FORCE_IN_BASE] = last_tick, brake_ticks, float(force_in_base)
    c[C_FORCE_MAX], c[C_DEPTH_MAX] = force_max_n, depth_max_m
    c[C_CONTACT_TICK], c[C_CONTACT_BY] = contact_tick, contact_by_tick
    return c


def _compile(inlined_sources: str):
    """numba caches ``robot_tick`` against this file only; the digest of the files it inlines
    enters its cache key (as :func:`ufic._compile_loop` explains for the simulation's loop)."""

    @njit(cache=True)
    def robot_tick(
        now_ms,
        q,
        dq,
        raw,
        F_T_EE,
        ref_pos,
        ref_quat,
        ref_twist,
        f_d,
        q_posture,
        bias,
        ctrl_max,
        params,
        state,
        work,
        kin,
        plant,
        ctrl,
        ticks,
        rows,
        c,
    ):
        """One tick of the robot's controller from its joints ``q``, ``dq`` and the force
        source's reading ``raw`` (6: the wrench the tool exerts, base frame if
        ``c[C_FORCE_IN_BASE]`` else tool frame). Writes the torque into ``ctrl``; ``plant``
        (6 x 7 Jacobian, then pos, R, twist, wrench, f_cntr in its last row block) holds this
        tick's plant for the caller; returns the bits above."""
        tick = int(c[C_TICK]) + 1
        c[C_TICK] = tick
        if c[C_PREV_MS] >= 0.0 and now_ms - c[C_PREV_MS] > 1.0:
            c[C_MISSED] += now_ms - c[C_PREV_MS] - 1.0
        c[C_PREV_MS] = now_ms
        J, pos, R, v, wrench, f_cntr = plant
        kinematics.ee_pose_and_jacobian(q, F_T_EE, kin, pos, R, J)
        if c[C_FORCE_IN_BASE] > 0.0:
            for i in range(3):
                wrench[i] = R[0, i] * raw[0] + R[1, i] * raw[1] + R[2, i] * raw[2]
                wrench[3 + i] = R[0, i] * raw[3] + R[1, i] * raw[4] + R[2, i] * raw[5]
        else:
            for i in range(6):
                wrench[i] = raw[i]
        f_n = wrench[2]
        row_ref = min(tick, ref_pos.shape[0] - 1)
        sigma, drawn, _, v_n = ufic.control_tick(
            J,
            q,
            dq,
            pos,
            R,
            f_n,
            ref_pos[row_ref],
            ref_quat[row_ref],
            ref_twist[row_ref],
            f_d,
            q_posture,
            bias,
            ctrl_max,
            params,
            state,
            work,
            v,
            f_cntr,
            ctrl,
        )
        out = 0
        total = 0.0
        for i in range(ctrl.shape[0]):
            total += ctrl[i]
        if not np.isfinite(total):  # NaN or inf anywhere reaches the sum
            return NON_FINITE
        touch = np.sqrt(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2)
        if touch > c[C_PEAK_N]:
            c[C_PEAK_N] = touch
        if tick == 1:  # row 0: the pose the torque loop starts from
            for i in range(3):
                rows[0, R_POS + i] = pos[i]
                for j in range(3):
                    rows[0, R_ROT + 3 * i + j] = R[i, j]
        if tick <= ticks.shape[1]:
            ufic.record_tick(ticks, tick - 1, touch, 0.0, pos[2], sigma, f_n, v_n, state)
        c[C_DRAWN] += drawn
        c[C_FN_SUM] += f_n
        c[C_N] += 1.0
        if state[ufic.S_HALTED] > 0.0 and c[C_HALTED_TICK] < 0.0:
            c[C_HALTED_TICK] = tick
        if c[C_N] == TICKS_PER_PERIOD and c[C_ROW] < rows.shape[0] - 1:
            k = int(c[C_ROW]) + 1
            c[C_ROW] = k
            n = c[C_N]
            rows[k, _POWER] = c[C_DRAWN] / (n * params[ufic.P_DT])
            rows[k, _DRAWN] = c[C_DRAWN]
            rows[k, _INJECTED] = c[C_INJECT]
            rows[k, _TANK] = state[ufic.S_ENERGY]
            rows[k, _FORCE] = c[C_FN_SUM] / n
            rows[k, _CONTACT] = 1.0 if f_n > params[ufic.P_FCONTACT] else 0.0
            rows[k, _VALVE] = (
                tank.valve(state[ufic.S_ENERGY], params[ufic.P_EPS]) if state[ufic.S_HALTED] == 0.0 else 0.0
            )
            for i in range(3):
                rows[k, R_POS + i] = pos[i]
                for j in range(3):
                    rows[k, R_ROT + 3 * i + j] = R[i, j]
            for i in range(6):
                rows[k, R_TWIST + i] = v[i]
                rows[k, R_WRENCH + i] = wrench[i]
                rows[k, R_FCNTR + i] = sigma * f_cntr[i]
            c[C_DRAWN], c[C_FN_SUM], c[C_N] = 0.0, 0.0, 0.0
            out |= PERIOD_END
        fault, value = 0, 0.0
        if c[C_FORCE_MAX] > 0.0 and touch > c[C_FORCE_MAX]:
            c[C_OVER] += 1.0
            if c[C_OVER] >= FORCE_TICKS:
                fault, value = F_FORCE, touch
        else:
            c[C_OVER] = 0.0
        if f_d > 0.0 and c[C_DEPTH_MAX] > 0.0:
            surface = ref_pos[min(max(tick, int(c[C_CONTACT_TICK])), ref_pos.shape[0] - 1)]
            depth = R[0, 2] * (pos[0] - surface[0]) + R[1, 2] * (pos[1] - surface[1]) + R[2, 2] * (pos[2] - surface[2])
            if depth > c[C_DEPTH_MAX]:
                fault, value = F_DEEP, depth
            elif depth < -c[C_DEPTH_MAX] and tick >= c[C_CONTACT_TICK] and f_n > params[ufic.P_FCONTACT]:
                fault, value = F_SHORT, depth
        if f_d > 0.0 and c[C_CONTACT_BY] > 0.0 and tick >= c[C_CONTACT_BY] and state[ufic.S_TCONTACT] < 0.0:
            fault, value = F_NO_CONTACT, 0.0
        if fault > 0:
            c[C_FAULT], c[C_FAULT_VALUE], c[C_FAULT_TICK] = fault, value, tick
            ufic.halt(state)  # nothing more is paid
            for i in range(ctrl.shape[0]):
                ctrl[i] = 0.0
            return out | FAULT | DONE
        if tick >= c[C_LAST_TICK] or (c[C_HALTED_TICK] >= 0.0 and tick - c[C_HALTED_TICK] >= c[C_BRAKE_TICKS]):
            out |= DONE
        inlined_sources  # noqa: B018 -- referenced, so that it is part of the cache key
        return out

    return robot_tick


robot_tick = _compile(ufic.source_digest(ufic, tank, linalg, kinematics))


def plant_arrays():
    """The arrays ``robot_tick`` writes the tick's plant into: (J, pos, R, twist, wrench, f_cntr)."""
    return (np.zeros((6, 7)), np.zeros(3), np.eye(3), np.zeros(6), np.zeros(6), np.zeros(6))
