"""Unified force-impedance control (UFIC) with an energy tank, compiled for the 1 kHz loop.

Per control step (paper, eqs. UFIC and tank):

    f_imp  = -K x~ + D xdot_d              stiffness on the pose error + damping feed-forward
    f_frc  = R (f_ref + k_p f~ + k_i int f~) along the tool axis, f~ = f_ref - f_n
    f_cntr = f_imp + f_frc                  paid by the tank, gated by the valve sigma
    tau    = J^T (sigma f_cntr - D xdot) + sigma tau_null + tau_bias

Choices, and why (measured; see ``docs/physics.md``):
- K and D are diagonal in the tool frame. The tool-axis stiffness defaults to 0: that
  direction is force-controlled, the usual split in force-impedance control, so the
  normal motion is driven by the force loop alone (and falls when contact is lost).
- The damping ``-D (xdot - xdot_d)`` is split: its passive part ``-D xdot`` acts outside
  the tank and the valve, so a closed valve leaves a damped (braking) arm, never a
  coasting one, and it cannot hide energy from the tank (damping paid through the tank
  would refund the force loop's work during a fall and keep the valve open). The
  feed-forward ``D xdot_d`` that drags the tool along the plan does work, so the tank
  pays for it.
- ``tau_null`` (posture of the redundant joint, projected into the null space of J^T)
  moves joints without moving the tool; its work ``qdot^T tau_null`` is paid by the tank.
- ``tau_bias`` is MuJoCo's gravity + Coriolis compensation, outside the tank as in the paper.
- The force loop ramps: before the first contact it pushes with ``approach_force_n`` (a
  guarded approach), then ramps ``f_ref`` to ``f_d`` over ``force_ramp_s``. The integral is
  clamped (anti-windup) at ``integral_limit_n``; it still winds up to that clamp after a
  contact loss, which is the hazard the energy tank must catch.
- **Halt** (``S_HALTED``, persistent until reset): the valve is forced shut (nothing is paid,
  ``sigma = 0``) and the force integral is reset and frozen; gravity compensation and the
  passive damping ``-D xdot`` stay, so the arm is braked, not held. Set by :func:`halt`, from
  Python (``UficController.halt``) or by the contact watch (``_contact_watch``, rule and
  thresholds in :mod:`tmskills.control.watch`), which runs at every tick when enabled. Without
  a halt and with the watch off, a tick computes exactly what a loop without the watch would:
  the watch costs nothing to a skill that does not use it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numba import njit

from tmskills import mujoco_c as mjc
from tmskills.cell import linalg
from tmskills.cell.linalg import cholesky_solve
from tmskills.control import tank
from tmskills.control.tank import controller_power, valve

# Layout of the packed parameter vector.
P_K, P_D = 0, 6
P_KP, P_KI, P_ILIM, P_KNS, P_DNS, P_EPS, P_FCONTACT, P_RAMP, P_FAPPROACH, P_TOOLWEIGHT, P_DT = range(12, 23)
P_TOOLCOM = 23  # 3: tool centre of mass in the sensor frame
# The contact watch (tmskills.control.watch.ContactWatch.pack writes them; all 0: off).
P_WATCH_ON, P_WATCH_FORCE, P_WATCH_SPEED, P_WATCH_TICKS, P_WATCH_ARM, P_WATCH_LATENCY = range(26, 32)
P_WATCH_TAU = 32  # time constant of the watch's low-pass filters (s)
P_EMAX = 33  # the tank's ceiling (J): tank.over_ceiling
N_PARAMS = 34
# Layout of the persistent controller state.
S_FINT, S_ENERGY, S_TCONTACT, S_INJECT_TICK = 0, 1, 2, 3
# The halt and the contact watch: halted (0/1), watch armed (0/1), consecutive ticks that met
# the watch's rule, ticks left before a triggered halt takes effect (-1: none pending), and
# the watch's low-pass filtered normal force (N) and speed into the surface (m/s).
S_HALTED, S_WATCH_ARMED, S_WATCH_COUNT, S_HALT_COUNTDOWN, S_WATCH_F, S_WATCH_V = 4, 5, 6, 7, 8, 9
S_REFUSED = 10  # energy the tank's ceiling refused since the reset (J)
N_STATE = 11
# Layout of the per-step accumulators (zeroed before each environment step).
O_DRAWN, O_FN_SUM, O_N, O_FN_LAST, O_SAT, O_CLOSED, O_CONTACT_STEPS, O_CONTACT_LAST = range(8)
O_WRENCH = 8  # 6: last load-compensated F/T wrench, tool frame (N, N m)
O_TWIST = 14  # 6: last TCP twist, world frame
O_BOARD_STEPS = 20  # ticks in which the pad touched the board under the surface (if any)
N_OUT = 21
# Layout of the optional per-tick record: one row per quantity, one column per 1 kHz tick.
T_TOUCH, T_TCP_Z, T_ON_BOARD, T_VALVE = range(4)
# What the contact watch reads: the normal force the controller measured (F/T, noise added if
# any), the TCP speed along the tool axis (into the surface > 0), and whether halted.
T_FORCE, T_SPEED_N, T_HALTED = 4, 5, 6
# What the contact watch made of it, at the end of the tick: its low-pass filtered force (N)
# and speed (m/s), and whether it is armed. Read back, not recomputed: the margins of
# tmskills.morph.experiments.watch_margins are those of the rule that ran.
T_WATCH_F, T_WATCH_V, T_WATCH_ARMED = 7, 8, 9
N_TICK = 10


@dataclass(frozen=True)
class UficGains:
    """Controller gains and thresholds. Units: N/m, N m/rad, N s/m, N m s/rad, N, s, J.

    Defaults follow the Panda's published ranges (Franka's Cartesian stiffness
    10-3000 N/m and 1-300 N m/rad; damping 2 sqrt(k) as in franka_ros' example).
    """

    stiffness_trans: tuple[float, float, float] = (1000.0, 1000.0, 0.0)
    stiffness_rot: tuple[float, float, float] = (100.0, 100.0, 100.0)
    damping_trans: tuple[float, float, float] = (63.0, 63.0, 63.0)
    damping_rot: tuple[float, float, float] = (20.0, 20.0, 20.0)
    force_kp: float = 0.5
    force_ki: float = 10.0  # 1/s
    integral_limit_n: float = 10.0
    nullspace_stiffness: float = 20.0
    nullspace_damping: float = 9.0
    tank_epsilon_j: float = 1e-3
    contact_force_n: float = 1.0
    force_ramp_s: float = 0.3
    approach_force_n: float = 2.0
    tank_max_j: float = tank.TANK_MAX_J

    def __post_init__(self):
        for f in fields(self):
            value = np.asarray(getattr(self, f.name), dtype=float)
            if not np.all(np.isfinite(value)) or np.any(value < 0):
                raise ValueError(f"gain {f.name} must be finite and >= 0, got {value}")

    def pack(self, tool_weight_n: float, tool_com_m, dt_s: float) -> np.ndarray:
        p = np.zeros(N_PARAMS)
        p[P_K : P_K + 3], p[P_K + 3 : P_K + 6] = self.stiffness_trans, self.stiffness_rot
        p[P_D : P_D + 3], p[P_D + 3 : P_D + 6] = self.damping_trans, self.damping_rot
        p[P_KP], p[P_KI], p[P_ILIM] = self.force_kp, self.force_ki, self.integral_limit_n
        p[P_KNS], p[P_DNS] = self.nullspace_stiffness, self.nullspace_damping
        p[P_EPS], p[P_FCONTACT] = self.tank_epsilon_j, self.contact_force_n
        p[P_RAMP], p[P_FAPPROACH] = self.force_ramp_s, self.approach_force_n
        p[P_TOOLWEIGHT], p[P_DT] = tool_weight_n, dt_s
        p[P_TOOLCOM : P_TOOLCOM + 3] = tool_com_m
        p[P_EMAX] = self.tank_max_j
        return p


N_ARM = 7  # the arm's joints come first in qpos, qvel and ctrl (UficController checks)


@njit(cache=True)
def _rotation_error(R, Rd, E, out):
    """Rotation vector of R Rd^T (world frame): the axis-angle that takes Rd to R (E: scratch)."""
    for i in range(3):
        for j in range(3):
            E[i, j] = R[i, 0] * Rd[j, 0] + R[i, 1] * Rd[j, 1] + R[i, 2] * Rd[j, 2]
    c = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    theta = np.arccos(c)
    s = np.sin(theta)
    scale = 0.5 if s < 1e-9 else 0.5 * theta / s
    out[0] = scale * (E[2, 1] - E[1, 2])
    out[1] = scale * (E[0, 2] - E[2, 0])
    out[2] = scale * (E[1, 0] - E[0, 1])


@njit(cache=True)
def _quat_to_mat(q, R):
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


# ---------------------------------------------------------------- the stages of one 1 kHz tick
@njit(cache=True, inline="always")
def _twist(J, qd, v):
    """TCP twist in the world frame, ``v = J qdot``."""
    for i in range(6):
        acc = 0.0
        for j in range(N_ARM):
            acc += J[i, j] * qd[j]
        v[i] = acc


@njit(cache=True, inline="always")
def _pose_error(pos, R, ref_pos, ref_quat, Rd, E, e):
    """Pose error, world frame: ``p - p_d``, then the rotation vector of ``R R_d^T``."""
    for i in range(3):
        e[i] = pos[i] - ref_pos[i]
    _quat_to_mat(ref_quat, Rd)
    _rotation_error(R, Rd, E, e[3:])


@njit(cache=True, inline="always")
def _load_compensated_wrench(ft, R, params, wrench) -> float:
    """Wrench the tool exerts on its surroundings (tool frame); returns f_n along the tool axis.

    The F/T sensor reads the flange's force and torque on the tool; adding the tool's weight
    and its moment about the sensor compensates the load, as on a real wrist sensor.
    """
    c = params[P_TOOLCOM : P_TOOLCOM + 3]
    w0 = -params[P_TOOLWEIGHT] * R[2, 0]  # the weight, in the tool frame
    w1 = -params[P_TOOLWEIGHT] * R[2, 1]
    w2 = -params[P_TOOLWEIGHT] * R[2, 2]
    wrench[0] = ft[0] + w0
    wrench[1] = ft[1] + w1
    wrench[2] = ft[2] + w2
    wrench[3] = ft[3] + c[1] * w2 - c[2] * w1
    wrench[4] = ft[4] + c[2] * w0 - c[0] * w2
    wrench[5] = ft[5] + c[0] * w1 - c[1] * w0
    return wrench[2]


@njit(cache=True, inline="always")
def _force_reference(f_n, f_d, params, state) -> float:
    """f_ref: a gentle push (``approach_force_n``) until the first contact, then a ramp to f_d.

    The ramp keeps the command from jumping from the approach force to f_d at touch-down.
    """
    if state[S_TCONTACT] < 0.0 and f_n > params[P_FCONTACT]:
        state[S_TCONTACT] = 0.0
    if f_d <= 0.0:
        return 0.0
    if state[S_TCONTACT] < 0.0:
        return min(f_d, params[P_FAPPROACH])
    ramp = 1.0 if params[P_RAMP] <= 0.0 else min(1.0, state[S_TCONTACT] / params[P_RAMP])
    state[S_TCONTACT] += params[P_DT]
    return f_d * ramp


@njit(cache=True, inline="always")
def _force_command(f_ref, f_n, f_d, params, state) -> float:
    """Pressing force to command (>= 0): feed-forward f_ref + PI on its error.

    The integral runs only after the first contact and is clamped (anti-windup) so that its
    share ``k_i * int`` stays within ``integral_limit_n``.
    """
    if f_d <= 0.0:
        return 0.0
    f_err = f_ref - f_n
    if state[S_TCONTACT] >= 0.0 and state[S_HALTED] == 0.0:  # frozen (at 0) once halted
        state[S_FINT] += f_err * params[P_DT]
        lim = params[P_ILIM] / max(params[P_KI], 1e-12)
        state[S_FINT] = min(lim, max(-lim, state[S_FINT]))
    return max(0.0, f_ref + params[P_KP] * f_err + params[P_KI] * state[S_FINT])


@njit(cache=True, inline="always")
def _impedance_wrench(R, e, v, twist_d, params, f_cntr, f_pass):
    """Cartesian impedance, diagonal gains in the tool frame rotated to the world.

    ``f_cntr = -K e + D xdot_d`` is the part the tank pays; ``f_pass = -D xdot`` is the
    passive damping outside the tank and valve (module docstring).
    """
    for blk in range(2):
        o = 3 * blk
        for i in range(3):
            fk = 0.0
            ff = 0.0
            fp = 0.0
            for a in range(3):
                # (R diag(g) R^T)[i, :] . x  =  sum_a R[i,a] g[a] (R[:,a] . x)
                pe = R[0, a] * e[o] + R[1, a] * e[o + 1] + R[2, a] * e[o + 2]
                pv = R[0, a] * v[o] + R[1, a] * v[o + 1] + R[2, a] * v[o + 2]
                pvd = R[0, a] * twist_d[o] + R[1, a] * twist_d[o + 1] + R[2, a] * twist_d[o + 2]
                fk -= R[i, a] * params[P_K + o + a] * pe
                ff += R[i, a] * params[P_D + o + a] * pvd
                fp -= R[i, a] * params[P_D + o + a] * pv
            f_cntr[o + i] = fk + ff
            f_pass[o + i] = fp


@njit(cache=True, inline="always")
def _add_normal_force(R, f_cmd, f_cntr):
    """The force loop acts along the tool axis (R's third column)."""
    for i in range(3):
        f_cntr[i] += R[i, 2] * f_cmd


@njit(cache=True, inline="always")
def _nullspace_torque(J, q, qd, q_posture, params, t0, Jt0, JJt, y, tau_null):
    """Posture torque projected into the null space of J^T, so it moves no part of the task.

    ``(I - J^T J^+T)(-K_ns (q - q0) - D_ns qdot)`` with ``J^+ = J^T (J J^T + 1e-6 I)^-1``
    (the regularisation keeps the solve finite near singular poses).
    """
    for j in range(N_ARM):
        t0[j] = -params[P_KNS] * (q[j] - q_posture[j]) - params[P_DNS] * qd[j]
    for i in range(6):
        acc = 0.0
        for j in range(N_ARM):
            acc += J[i, j] * t0[j]
        Jt0[i] = acc
        for m in range(i + 1):
            acc = 0.0
            for j in range(N_ARM):
                acc += J[i, j] * J[m, j]
            JJt[i, m] = acc
            JJt[m, i] = acc
        JJt[i, i] += 1e-6
    cholesky_solve(JJt, Jt0, y)
    for j in range(N_ARM):
        acc = 0.0
        for i in range(6):
            acc += J[i, j] * y[i]
        tau_null[j] = t0[j] - acc


@njit(cache=True, inline="always")
def _tank_tick(state, params, v, f_cntr, qd, tau_null):
    """Fill the tank with this tick's share of the injection, then pay the controller's power.

    Returns (sigma, energy drawn). Spreading a period's injection over its ticks keeps a tank
    filled for just the next period from running dry mid-period and chattering the valve.

    The tank never goes below zero: a tick that would draw more than the tank holds is paid
    only what is left, and the controller's paid part acts scaled by the same fraction
    (its power is linear in sigma), so the energy drawn is exactly the energy released. The
    tank then holds 0 and the valve shuts from the next tick on. Nor above its ceiling
    (:func:`_tank_ceiling`).
    """
    state[S_ENERGY] += state[S_INJECT_TICK]
    sigma = valve(state[S_ENERGY], params[P_EPS])
    drawn = sigma * controller_power(v, f_cntr, qd, tau_null) * params[P_DT]
    if drawn > state[S_ENERGY]:
        sigma *= state[S_ENERGY] / drawn
        drawn = state[S_ENERGY]
    state[S_ENERGY] -= drawn
    _tank_ceiling(state, params)
    return sigma, drawn


@njit(cache=True, inline="always")
def _tank_ceiling(state, params):
    """``E <= E_max`` (:mod:`tmskills.control.tank`): what is above is not stored, it is counted
    in ``S_REFUSED``. One comparison a tick while the tank is below its ceiling."""
    refused = tank.over_ceiling(state[S_ENERGY], params[P_EMAX])
    if refused > 0.0:
        state[S_REFUSED] += refused
        state[S_ENERGY] = params[P_EMAX]


@njit(cache=True, inline="always")
def _halted_tick(state, params):
    """A halted tick: the injection is stored as usual, the valve is shut, nothing is paid."""
    state[S_ENERGY] += state[S_INJECT_TICK]
    _tank_ceiling(state, params)
    return 0.0, 0.0


@njit(cache=True, inline="always")
def halt(state):
    """Halt (module docstring): the one definition, for the watch in the loop and for Python."""
    state[S_HALTED] = 1.0
    state[S_FINT] = 0.0
    state[S_HALT_COUNTDOWN] = -1.0


@njit(cache=True, inline="always")
def _normal_speed(R, v) -> float:
    """TCP speed along the tool axis (R's third column), > 0 into the surface (m/s)."""
    return R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]


@njit(cache=True, inline="always")
def _contact_watch(f_n, v_n, f_d, params, state):
    """Halt when the surface is gone: the rule of :class:`tmskills.control.watch.ContactWatch`.

    Low-pass filters f_n and v_n (first order, ``P_WATCH_TAU``). Armed once the force ramp is
    done and the filtered force has reached ``P_WATCH_ARM * f_d`` (contact established);
    then ``P_WATCH_TICKS`` consecutive ticks with filtered ``f_n < P_WATCH_FORCE * f_d`` while
    the filtered speed into the surface exceeds ``P_WATCH_SPEED`` trigger a halt, which takes
    effect ``P_WATCH_LATENCY`` ticks later (0: this tick). Off while f_d <= 0.
    """
    if params[P_WATCH_ON] == 0.0 or state[S_HALTED] > 0.0:
        return
    a = 1.0 if params[P_WATCH_TAU] <= params[P_DT] else params[P_DT] / params[P_WATCH_TAU]
    state[S_WATCH_F] += a * (f_n - state[S_WATCH_F])
    state[S_WATCH_V] += a * (v_n - state[S_WATCH_V])
    if f_d <= 0.0:
        return
    if state[S_HALT_COUNTDOWN] >= 0.0:
        state[S_HALT_COUNTDOWN] -= 1.0
        if state[S_HALT_COUNTDOWN] < 0.0:
            halt(state)
        return
    if state[S_WATCH_ARMED] == 0.0:
        if state[S_TCONTACT] >= params[P_RAMP] and state[S_WATCH_F] >= params[P_WATCH_ARM] * f_d:
            state[S_WATCH_ARMED] = 1.0
        return
    if state[S_WATCH_F] < params[P_WATCH_FORCE] * f_d and state[S_WATCH_V] > params[P_WATCH_SPEED]:
        state[S_WATCH_COUNT] += 1.0
        if state[S_WATCH_COUNT] >= params[P_WATCH_TICKS]:
            if params[P_WATCH_LATENCY] <= 0.0:
                halt(state)
            else:
                state[S_HALT_COUNTDOWN] = params[P_WATCH_LATENCY] - 1.0
    else:
        state[S_WATCH_COUNT] = 0.0


@njit(cache=True, inline="always")
def _joint_torque(J, qfrc_bias, sigma, f_cntr, f_pass, tau_null, ctrl_max, ctrl) -> bool:
    """``tau = J^T (sigma f_cntr + f_pass) + sigma tau_null + tau_bias``, saturated at the
    motors' limits; returns whether any joint saturated."""
    saturated = False
    for j in range(N_ARM):
        tau = qfrc_bias[j] + sigma * tau_null[j]
        for i in range(6):
            tau += J[i, j] * (sigma * f_cntr[i] + f_pass[i])
        if tau > ctrl_max[j]:
            tau = ctrl_max[j]
            saturated = True
        elif tau < -ctrl_max[j]:
            tau = -ctrl_max[j]
            saturated = True
        ctrl[j] = tau
    return saturated


@njit(cache=True)
def workspace():
    """Scratch arrays for :func:`control_tick`, allocated once per loop (or per robot run)."""
    return (
        np.empty((3, 3)),
        np.empty((3, 3)),
        np.empty(6),
        np.empty(6),
        np.empty(N_ARM),
        np.empty(N_ARM),
        np.empty(6),
        np.empty(6),
        np.empty((6, 6)),
    )


@njit(cache=True, inline="always")
def control_tick(
    J,
    qpos,
    qvel,
    tcp_pos,
    R,
    f_n,
    ref_pos,
    ref_quat,
    ref_twist,
    f_d,
    q_posture,
    qfrc_bias,
    ctrl_max,
    params,
    state,
    work,
    v,
    f_cntr,
    ctrl,
):
    """One 1 kHz tick of UFIC + tank + valve + contact watch, whatever the plant.

    The plant is read, never touched: ``J`` (6 x 7, world frame, at the TCP), the arm's joint
    positions and velocities (``qpos``, ``qvel``: the arm's joints first), the TCP's position
    ``tcp_pos`` and rotation ``R`` (world), and ``f_n``, the pressing force along the tool axis
    (N, load-compensated). ``qfrc_bias`` is the compensation added to the torque outside the
    tank (MuJoCo's gravity + Coriolis in simulation; zero on a robot that compensates itself).
    Writes the joint torques into ``ctrl`` (saturated at ``ctrl_max``), the TCP twist into ``v``
    and the controller wrench into ``f_cntr``; updates ``state``. ``work`` comes from
    :func:`workspace`. Returns (sigma, energy drawn J, saturated, speed into the surface m/s).
    The simulation's loop and the robot back end call this same function.
    """
    Rd, E, e, f_pass, tau_null, t0, Jt0, y, JJt = work
    qd = qvel[:N_ARM]
    _twist(J, qd, v)
    _pose_error(tcp_pos, R, ref_pos, ref_quat, Rd, E, e)
    v_n = _normal_speed(R, v)
    _contact_watch(f_n, v_n, f_d, params, state)
    f_ref = _force_reference(f_n, f_d, params, state)
    f_cmd = _force_command(f_ref, f_n, f_d, params, state)
    _impedance_wrench(R, e, v, ref_twist, params, f_cntr, f_pass)
    _add_normal_force(R, f_cmd, f_cntr)
    _nullspace_torque(J, qpos, qd, q_posture, params, t0, Jt0, JJt, y, tau_null)
    if state[S_HALTED] > 0.0:
        sigma, drawn = _halted_tick(state, params)
    else:
        sigma, drawn = _tank_tick(state, params, v, f_cntr, qd, tau_null)
    saturated = _joint_torque(J, qfrc_bias, sigma, f_cntr, f_pass, tau_null, ctrl_max, ctrl)
    return sigma, drawn, saturated, v_n


@njit(cache=True, inline="always")
def record_tick(ticks, k, touch, on_board, tcp_z, sigma, f_n, v_n, state):
    """Column k of the tick record (rows ``T_*``), whatever the plant: ``touch`` the pad's
    contact force, ``on_board`` 1.0 where the pad touches the board, ``f_n`` and ``v_n`` what
    the controller (and the contact watch) read this tick, ``state`` the controller's at the
    tick's end. The simulation's loop and the robot back end write their ticks with it."""
    ticks[T_TOUCH, k] = touch
    ticks[T_TCP_Z, k] = tcp_z
    ticks[T_ON_BOARD, k] = on_board
    ticks[T_VALVE, k] = sigma
    ticks[T_FORCE, k] = f_n
    ticks[T_SPEED_N, k] = v_n
    ticks[T_HALTED, k] = state[S_HALTED]
    ticks[T_WATCH_F, k] = state[S_WATCH_F]
    ticks[T_WATCH_V, k] = state[S_WATCH_V]
    ticks[T_WATCH_ARMED, k] = state[S_WATCH_ARMED]


def source_digest(*modules) -> str:
    """A digest of the source files whose code a cached compiled loop inlines (see below)."""
    return hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in modules)).hexdigest()


def _compile_loop(inlined_sources: str):
    """The 1 kHz loop, cached on disk by numba (``__pycache__`` beside this file).

    numba checks a cached function against its own file only, not against the files whose
    code it compiles in. It does hash a closure's contents into the cache key, so the
    digest of tank.py, mujoco_c.py and linalg.py (its Cholesky solve) enters as
    ``inlined_sources``: editing any of them compiles the loop afresh instead of running stale
    machine code.

    Where the cache lives (numba's order, checked with an editable and a plain install):
    NUMBA_CACHE_DIR if set; else ``__pycache__`` beside this file if writable (both installs
    into a user's venv); else numba's user-wide folder (~/.cache/numba on Linux, e.g. for a
    read-only system site-packages). If none is writable, numba refuses at import
    ("cannot cache function ...: no locator available"): set NUMBA_CACHE_DIR.
    """

    # nogil: no Python object inside, so n environments step in n threads (tmskills.envs.vector).
    @njit(cache=True, nogil=True)
    def run_substeps(
        fns,
        model_ptr,
        data_ptr,
        qpos,
        qvel,
        site_xpos,
        site_xmat,
        sensordata,
        qfrc_bias,
        ctrl,
        ctrl_max,
        jac,
        tcp_site,
        ft_adr,
        touch_adr,
        ref_pos,
        ref_quat,
        ref_twist,
        ref_force,
        q_posture,
        params,
        state,
        out,
        last_wrench,
        board_adr,
        ticks,
        ft_noise,
    ):
        """Advance the physics by ``len(ref_pos)`` 1 kHz steps under UFIC + tank.

        ``fns`` is :data:`mujoco_c.FUNCTIONS`. ``state`` (force integral, tank energy, time
        since first contact) persists across calls; ``out`` accumulates this call's energy
        drawn, force and valve statistics. ``ticks`` (``N_TICK`` rows, one column per tick, or
        none) receives the per-tick record; ``board_adr`` is the pad-board contact sensor's
        sensordata address, -1 without a board. ``ft_noise`` (one value per tick, N, or none)
        is added to the normal force the controller and the contact watch read (a noisy F/T
        sensor); the observation's wrench stays the simulator's.
        """
        work = workspace()
        v = np.empty(6)
        f_cntr = np.empty(6)
        wrench = out[O_WRENCH : O_WRENCH + 6]
        for k in range(ref_pos.shape[0]):
            mjc.mj_step1(fns, model_ptr, data_ptr)
            mjc.mj_jacSite(fns, model_ptr, data_ptr, jac.ctypes.data, jac[3:].ctypes.data, tcp_site)
            J = jac[:, :N_ARM]
            R = site_xmat[tcp_site].reshape(3, 3)
            f_n = _load_compensated_wrench(sensordata[ft_adr : ft_adr + 6], R, params, wrench)
            if ft_noise.shape[0] > 0:
                f_n += ft_noise[k]
            in_contact = sensordata[touch_adr] > 0.0
            sigma, drawn, saturated, v_n = control_tick(
                J,
                qpos,
                qvel,
                site_xpos[tcp_site],
                R,
                f_n,
                ref_pos[k],
                ref_quat[k],
                ref_twist[k],
                ref_force[k],
                q_posture,
                qfrc_bias,
                ctrl_max,
                params,
                state,
                work,
                v,
                f_cntr,
                ctrl,
            )

            # This period's statistics.
            out[O_DRAWN] += drawn
            if sigma == 0.0:
                out[O_CLOSED] += 1.0
            if saturated:
                out[O_SAT] += 1.0
            out[O_CONTACT_LAST] = 1.0 if in_contact else 0.0
            if in_contact:
                out[O_CONTACT_STEPS] += 1.0
            out[O_FN_SUM] += f_n
            out[O_FN_LAST] = f_n
            out[O_N] += 1.0
            for i in range(6):
                last_wrench[i] = sigma * f_cntr[i]
                out[O_TWIST + i] = v[i]
            mjc.mj_step2(fns, model_ptr, data_ptr)
            # Read after mj_step2: the touch sensor then holds this tick's contact forces;
            # positions and the pad-board contact are those mj_step1 computed, which the
            # controller acted on.
            on_board = 1.0 if board_adr >= 0 and sensordata[board_adr] > 0.0 else 0.0
            out[O_BOARD_STEPS] += on_board
            if ticks.shape[1] > 0:
                record_tick(ticks, k, sensordata[touch_adr], on_board, site_xpos[tcp_site, 2], sigma, f_n, v_n, state)

        inlined_sources  # noqa: B018 -- referenced, so that it is part of the cache key

    return run_substeps


run_substeps = _compile_loop(source_digest(tank, mjc, linalg))
