"""A pool that steps N environments in one call: the physics of all of them at once, on one
thread per core, with no Python between one environment's physics and the next.

EnvPool's design (a thread pool that steps a batch of environments per call and hands back
arrays) on this project's compiled loop. One vector step is three phases:

1. **begin**, in the calling thread, per environment: its checks and the step's reference
   (the environment's own ``_step_begin``, the same Python as a single ``step``), loaded into
   buffers kept per simulator (:class:`tmskills.envs.periods.PeriodsJob`);
2. **physics**, on every lane at once: one compiled ``nogil`` call per lane (:func:`run_lane`)
   runs the control periods of all its environments, reading where each environment's
   buffers and MuJoCo state are from one table of addresses (:data:`ROW_FIELDS`), with the
   fault checks inside (:func:`tmskills.envs.periods.run_periods`, the same call and so the
   same bits as a single environment);
3. **end**, in the calling thread, per environment: statistics, observation, reward and
   info (the environment's own ``_step_end``), the time limit, and the autoreset.

The whole step of ``Wiping-v0`` and of ``TankSchedule-v1`` runs in phase 2 (kinds 1 and 2 of
:func:`run_lane`: the action's map, the reference, the periods, the observation, the reward
terms and the info numbers, written into preallocated arrays), so phases 1 and 3 shrink to the
checks, the batched infos built from those arrays and the time limit; ``WipeDirt-v1``'s
reference and observation stay Python around its compiled periods and cleaning.

Each environment's results are those of a single environment with the same seed and actions,
to the bit, across resets (``tests/test_pool.py``, all three registered ids): only the place
where the physics runs differs. :class:`PoolVectorEnv` is Gymnasium's face (``gym.make_vec(id,
n, vectorization_mode="vector_entry_point")``), :func:`pool_vec_env` Stable-Baselines3's.

Faults stay with their environment: an unstable simulation ends that environment's episode
(``info["fault"]``) and the autoreset starts its next one; an action with NaN or inf ends that
environment's episode as a fault (reward 0, ``info["fault"] = "action contains NaN or inf"``)
without stepping it. A wrong action shape or dtype is one ``ValueError`` naming the env index,
raised before anything is stepped. An interrupted step (Ctrl-C) closes the pool: no thread is
left running, and a closed pool refuses to step.

The common step (every env's row set up by its last step, nothing changed since but the state
arrays the compiled code keeps) is the **steady step** (:meth:`PoolCore.step_steady`): no Python
per env but a check that each env's row still holds (a few attribute reads), the action batch
checked and copied, the faults and ends found and the batched results gathered by one compiled
call each, and the infos a :class:`tmskills.envs.lazy_infos.LazyInfos` whose arrays are built
from a copy of the step's info rows when a key is read. Anything else (a reset, an end, a
rotation, F/T noise, a fault's autoreset) takes the full step once, which sets the rows up again.

What still runs in Python per step is the serial share of a pooled step, which
``scripts/bench_env.py --serial [--profile]`` measures (:attr:`PoolCore.timing`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium.error import ClosedEnvironmentError
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit
from llvmlite import ir
from numba import carray, njit, types
from numba.extending import intrinsic

from tmskills import mujoco_c
from tmskills.cell import linalg
from tmskills.control import tank, ufic
from tmskills.envs import faults, periods, wiping
from tmskills.envs.checks import EpisodeGuard
from tmskills.envs.lazy_infos import LazyInfos
from tmskills.envs.vector import (
    ThreadVectorEnv,
    Workers,
    copy_infos,
    default_threads,
    empty_info_array,
    is_numeric_info,
    thread_vec_env_class,
)
from tmskills.envs.wiping import WipingEnv

MAX_ENVS = 4096  # a bound on num_envs: each environment is a MuJoCo model and its buffers
NAN_ACTION = "action contains NaN or inf"

# ------------------------------------------------------------------ the table of addresses
# One int64 row per environment: where compiled code finds its simulator's state and this
# step's buffers (addresses of arrays the Python objects own and keep alive), and their sizes.
ROW_FIELDS = (
    "active",
    "model",
    "data",
    "qpos",
    "nq",
    "qvel",
    "nv",
    "site_xpos",
    "nsite",
    "site_xmat",
    "sensordata",
    "nsensordata",
    "qfrc_bias",
    "ctrl",
    "nu",
    "ctrl_max",
    "jac",
    "tcp_site",
    "ft_adr",
    "touch_adr",
    "ref_pos",
    "ref_quat",
    "ref_twist",
    "ref_force",
    "periods",
    "ticks",
    "q_posture",
    "params",
    "nparams",
    "state",
    "nstate",
    "out",
    "nout",
    "last_wrench",
    "board_adr",
    "noise",
    "noise_cols",
    "warnings",
    "nwarnings",
    "watched",
    "nwatched",
    "warning_base",
    "limits",
    "bound",
    "bound_ny",
    "bound_nx",
    "rows",
    # The whole step of Wiping-v0 (kind 1): the action, the episode's state, the
    # reference, the action's bounds and where the observation and info numbers go.
    "kind",
    "action",
    "ep",
    "all_pos",
    "all_quat",
    "all_twist",
    "ref_len",
    "low",
    "high",
    "obs",
    "info",
    # TankSchedule-v1's own halves around its simulator's step (kind 2): its action, its state
    # between steps, its parameters, the episode's per-step rows, the observation's bounds and
    # where its observation and info numbers go.
    "task_action",
    "task_state",
    "task_params",
    "task_rows",
    "task_len",
    "task_low",
    "task_high",
    "task_obs",
    "task_info",
)
(
    F_ACTIVE,
    F_MODEL,
    F_DATA,
    F_QPOS,
    F_NQ,
    F_QVEL,
    F_NV,
    F_SITE_XPOS,
    F_NSITE,
    F_SITE_XMAT,
    F_SENSOR,
    F_NSENSOR,
    F_QFRC_BIAS,
    F_CTRL,
    F_NU,
    F_CTRL_MAX,
    F_JAC,
    F_TCP,
    F_FT,
    F_TOUCH,
    F_REF_POS,
    F_REF_QUAT,
    F_REF_TWIST,
    F_REF_FORCE,
    F_PERIODS,
    F_TICKS,
    F_POSTURE,
    F_PARAMS,
    F_NPARAMS,
    F_STATE,
    F_NSTATE,
    F_OUT,
    F_NOUT,
    F_LAST_WRENCH,
    F_BOARD,
    F_NOISE,
    F_NOISE_COLS,
    F_WARNINGS,
    F_NWARNINGS,
    F_WATCHED,
    F_NWATCHED,
    F_WARNING_BASE,
    F_LIMITS,
    F_BOUND,
    F_BOUND_NY,
    F_BOUND_NX,
    F_ROWS,
    F_KIND,
    F_ACTION,
    F_EP,
    F_ALL_POS,
    F_ALL_QUAT,
    F_ALL_TWIST,
    F_REF_LEN,
    F_LOW,
    F_HIGH,
    F_OBS,
    F_INFO,
    F_TASK_ACTION,
    F_TASK_STATE,
    F_TASK_PARAMS,
    F_TASK_ROWS,
    F_TASK_LEN,
    F_TASK_LOW,
    F_TASK_HIGH,
    F_TASK_OBS,
    F_TASK_INFO,
) = range(len(ROW_FIELDS))
N_FIELDS = len(ROW_FIELDS)
KIND_PERIODS, KIND_WIPING, KIND_TANK = 0, 1, 2

# TankSchedule-v1's numbers for its compiled halves (tmskills.tasks.tank_schedule keeps its
# episode's state in ``TankScheduleEnv._ts`` and its parameters in ``_tp`` in these layouts).
# State between steps: the step count, touched yet, tracked and scored steps so far, the held
# energy summed (J), the board hit yet, the scored steps of the episode.
TS_STEP, TS_TOUCHED, TS_TRACKED, TS_SCORED, TS_HELD, TS_HIT, TS_N_SCORED = range(7)
N_TS = 7
# Parameters: the skill's f_d (N), the injection cap (J), the control period (s), the five
# reward weights (REWARD_TERMS' order), the observation's energy scale (J), the tracking
# tolerance, the completion fraction, the injection map's exponent, the action's bounds.
(
    TP_FORCE,
    TP_CAP,
    TP_PERIOD,
    TP_W_TRACK,
    TP_W_ENERGY,
    TP_W_FALL,
    TP_W_BOARD,
    TP_W_FAULT,
    TP_ENERGY_SCALE,
    TP_TOLERANCE,
    TP_COMPLETE,
    TP_EXPONENT,
    TP_LOW,
    TP_HIGH,
) = range(14)
N_TP = 14
# The episode's rows, one column per skill step: scored (0/1), in the contact phase (0/1), the
# planned speed (m/s) and turn rate (rad/s).
ER_SCORED, ER_CONTACT_PHASE, ER_SPEED, ER_TURN = range(4)
N_ER = 4
# A compiled task step's numbers (one float64 row per env): the five reward terms in
# REWARD_TERMS' order, the reward, the end flags, this step's scored and tracked, the episode's
# tracked steps, held-energy mean and board hit so far, success; ``deferred``: the task's half
# was left to Python (a pad maybe inside the surface, measured in Python first).
TASK_INFO_FIELDS = (
    "reward_track",
    "reward_energy",
    "reward_fall",
    "reward_board",
    "reward_fault",
    "reward",
    "terminated",
    "truncated",
    "scored",
    "tracked",
    "tracked_steps",
    "held_energy_mean",
    "hit_board",
    "is_success",
    "deferred",
)
(
    TI_TRACK,
    TI_ENERGY,
    TI_FALL,
    TI_BOARD,
    TI_FAULT,
    TI_REWARD,
    TI_TERMINATED,
    TI_TRUNCATED,
    TI_SCORED,
    TI_TRACKED,
    TI_TRACKED_STEPS,
    TI_HELD_MEAN,
    TI_HIT,
    TI_SUCCESS,
    TI_DEFERRED,
) = range(len(TASK_INFO_FIELDS))
N_TI = len(TASK_INFO_FIELDS)
TASK_OBS_SIZE = 16

# The numbers of a compiled Wiping-v0 step (one float64 row per env): its info, reward and ends.
INFO_FIELDS = (
    "tank_energy",
    "energy_drawn",
    "energy_injected",
    "energy_refused",
    "power",
    "valve",
    "contact",
    "normal_force",
    "time_s",
    "code",
    "valve_closed_steps",
    "saturated_steps",
    "halted",
    "halted_at_s",
    "reward",
    "terminated",
    "truncated",
)
(
    I_TANK,
    I_DRAWN,
    I_INJECTED,
    I_REFUSED,
    I_POWER,
    I_VALVE,
    I_CONTACT,
    I_FORCE,
    I_TIME,
    I_CODE,
    I_CLOSED,
    I_SATURATED,
    I_HALTED,
    I_HALTED_AT,
    I_REWARD,
    I_TERMINATED,
    I_TRUNCATED,
) = range(len(INFO_FIELDS))
N_INFO = len(INFO_FIELDS)

# C functions the compiled step calls (addresses read at run time, as tmskills.mujoco_c does):
# MuJoCo's mju_mat2Quat (the observation's quaternion, as WipingEnv computes it) and the C
# library's pow (Python's ``x ** 2`` is pow(x, 2.0), which differs from x * x in the last bit
# about once in a thousand).
C_MAT2QUAT, C_POW = range(2)
C_FUNCTIONS = np.array(
    [
        ctypes.cast(mujoco_c._lib.mju_mat2Quat, ctypes.c_void_p).value,
        ctypes.cast(ctypes.CDLL(ctypes.util.find_library("m")).pow, ctypes.c_void_p).value,
    ],
    dtype=np.uint64,
)


def _address(array: np.ndarray) -> int:
    if not array.flags.c_contiguous:
        raise RuntimeError("the pool reads only C-contiguous arrays")
    return array.ctypes.data


def row_for(job: periods.PeriodsJob) -> np.ndarray:
    """``job``'s row of the table (kept on the job: every address in it is stable while the
    simulator lives). The arguments are those of ``UficController.loop_args``, in its order."""
    if job.pool_row is not None:
        return job.pool_row
    sim = job.sim
    (
        _,
        model,
        data,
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
    ) = job.arm
    q_posture, params, state, out, last_wrench, board_adr = job.own
    # MuJoCo's warning counters are an array of {int lastinfo; int number}: compiled code reads
    # them as one int32 array, ``number`` of warning w at 2 w + 1.
    warnings = sim.data.warning
    if warnings.number.ctypes.data - warnings.lastinfo.ctypes.data != 4 or warnings.number.strides != (8,):
        raise RuntimeError("MuJoCo's mjWarningStat is not {int lastinfo; int number}")
    job.watched_flat = np.ascontiguousarray(2 * job.watched + 1, dtype=np.int64)
    bound = job.bound = np.ascontiguousarray(sim._height_bound)
    row = np.zeros(N_FIELDS, dtype=np.int64)
    values = {
        F_MODEL: model,
        F_DATA: data,
        F_QPOS: _address(qpos),
        F_NQ: qpos.shape[0],
        F_QVEL: _address(qvel),
        F_NV: qvel.shape[0],
        F_SITE_XPOS: _address(site_xpos),
        F_NSITE: site_xpos.shape[0],
        F_SITE_XMAT: _address(site_xmat),
        F_SENSOR: _address(sensordata),
        F_NSENSOR: sensordata.shape[0],
        F_QFRC_BIAS: _address(qfrc_bias),
        F_CTRL: _address(ctrl),
        F_NU: ctrl.shape[0],
        F_CTRL_MAX: _address(ctrl_max),
        F_JAC: _address(jac),
        F_TCP: tcp_site,
        F_FT: ft_adr,
        F_TOUCH: touch_adr,
        F_REF_POS: _address(job.ref_pos),
        F_REF_QUAT: _address(job.ref_quat),
        F_REF_TWIST: _address(job.ref_twist),
        F_REF_FORCE: _address(job.ref_force),
        F_PERIODS: job.n_periods,
        F_TICKS: job.ref_pos.shape[1],
        F_POSTURE: _address(q_posture),
        F_PARAMS: _address(params),
        F_NPARAMS: params.shape[0],
        F_STATE: _address(state),
        F_NSTATE: state.shape[0],
        F_OUT: _address(out),
        F_NOUT: out.shape[0],
        F_LAST_WRENCH: _address(last_wrench),
        F_BOARD: board_adr,
        F_NOISE: _address(job.noise),
        F_NOISE_COLS: job.noise.shape[1],
        F_WARNINGS: warnings.lastinfo.ctypes.data,
        F_NWARNINGS: 2 * warnings.number.shape[0],
        F_WATCHED: _address(job.watched_flat),
        F_NWATCHED: job.watched_flat.shape[0],
        F_WARNING_BASE: _address(job.warning_base),
        F_LIMITS: _address(job.limits),
        F_BOUND: _address(bound),
        F_BOUND_NY: bound.shape[0],
        F_BOUND_NX: bound.shape[1],
        F_ROWS: _address(job.rows),
    }
    if job.noise.shape[1] == 0:
        values[F_NOISE] = _address(job.rows)  # never read: no noise
    if len(ctrl_max) != ufic.N_ARM or len(q_posture) != ufic.N_ARM or len(last_wrench) != 6:
        raise RuntimeError("the pool's table expects the arm's 7 joints")
    for field, value in values.items():
        row[field] = int(value)
    row[F_ACTIVE] = 1
    job.pool_row = row
    return row


@intrinsic
def _f64_at(typingctx, address):
    """A ``double *`` at an address held as an integer."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return types.CPointer(types.float64)(address), codegen


@intrinsic
def _f32_at(typingctx, address):
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float32)))

    return types.CPointer(types.float32)(address), codegen


@intrinsic
def _i64_at(typingctx, address):
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int64)))

    return types.CPointer(types.int64)(address), codegen


@intrinsic
def _i32_at(typingctx, address):
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int32)))

    return types.CPointer(types.int32)(address), codegen


@intrinsic
def _call_d_dd(typingctx, address, x, y):
    """``double f(double x, double y)`` at ``address`` (an integer)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        fn_type = ir.FunctionType(ir.DoubleType(), [ir.DoubleType(), ir.DoubleType()])
        return builder.call(builder.inttoptr(args[0], fn_type.as_pointer()), [args[1], args[2]])

    return types.float64(address, types.float64, types.float64), codegen


@njit(cache=True)
def _call_pow(cfns, x):
    """``x ** 2`` as the compiled step computes it (tested against Python's); ``cfns`` is
    :data:`C_FUNCTIONS` (an argument: a global array would be cached with this process's address)."""
    return _call_d_dd(cfns[C_POW], abs(x), 2.0)


# Where WipingEnv's observation keeps each part (OBS_LAYOUT) and the episode state its fields.
_O_POS, _O_QUAT, _O_TWIST, _O_WRENCH, _O_DPOS, _O_DQUAT, _O_DFORCE, _O_TANK, _O_VALVE, _O_Q, _O_QD = (
    wiping.OBS_SLICES[name].start
    for name in (
        "tcp_pos",
        "tcp_quat",
        "tcp_twist",
        "wrench",
        "desired_pos",
        "desired_quat",
        "desired_force",
        "tank_energy",
        "valve",
        "joint_pos",
        "joint_vel",
    )
)
_POS_SCALE2 = 0.01**2  # WipingEnv._reward's 1 cm, squared as Python squares it
_FAULT_REWARD = -100.0


@njit(cache=True, nogil=True)
def _wiping_begin(a, low, high, ep, all_pos, all_quat, all_twist, ref_pos, ref_quat, ref_twist, ref_force, state):
    """``WipingEnv._step_begin`` and ``_periods_job``'s loading, for an action without rotation
    steps and no rotation offset (the pool checks): the action clipped, the period's reference
    with the position offset (``_reference_slice``'s arithmetic in its order), the injection.
    Returns f_d."""
    for j in range(a.shape[0]):
        a[j] = min(max(a[j], low[j]), high[j])
    n = ref_pos.shape[1]
    i0 = min(int(ep[wiping.E_STEP]) * n + 1, all_pos.shape[0] - n)
    f_d = max(0.0, ep[wiping.E_REF_FORCE] + a[wiping.ACTION_FORCE])
    dpos_any = a[0] != 0.0 or a[1] != 0.0 or a[2] != 0.0
    off = ep[wiping.E_OFFSET_POS : wiping.E_OFFSET_POS + 3]
    shift = False
    if ep[wiping.E_HAS_OFFSET] != 0.0 or dpos_any:
        ep[wiping.E_HAS_OFFSET] = 1.0
        shift = off[0] != 0.0 or off[1] != 0.0 or off[2] != 0.0 or dpos_any
    period = ep[wiping.E_PERIOD]
    for k in range(n):
        ramp = (k + 1) / n
        for j in range(3):
            if shift:
                ref_pos[0, k, j] = (all_pos[i0 + k, j] + off[j]) + ramp * a[j]
                ref_twist[0, k, j] = all_twist[i0 + k, j] + a[j] / period
            else:
                ref_pos[0, k, j] = all_pos[i0 + k, j]
                ref_twist[0, k, j] = all_twist[i0 + k, j]
            ref_twist[0, k, 3 + j] = all_twist[i0 + k, 3 + j]
        for j in range(4):
            ref_quat[0, k, j] = all_quat[i0 + k, j]
        ref_force[0, k] = f_d
    if shift:
        for j in range(3):
            off[j] = off[j] + a[j]
    state[ufic.S_INJECT_TICK] = a[wiping.ACTION_INJECT] / n
    return f_d


@njit(cache=True, nogil=True)
def _wiping_end(
    cfns, f_d, a, ep, rows, ref_pos, ref_quat, ref_force, params, state, out, qpos, qvel, tcp_pos, tcp_mat, obs, info
):
    """``WipingEnv._periods_finish`` and ``_step_end`` for one period: the episode's state, the
    observation, reward, end flags and info numbers (the fault code as a number; a pad that may
    be inside the surface is measured by the pool in Python, as WipingEnv does)."""
    code = rows[0, periods.R_FAULT]
    ep[wiping.E_STEP] += 1.0
    time_s = ep[wiping.E_STEP] * ep[wiping.E_PERIOD]
    halted = rows[0, periods.R_HALTED] > 0
    if halted and ep[wiping.E_HALTED_AT] != ep[wiping.E_HALTED_AT]:
        ep[wiping.E_HALTED_AT] = time_s
    n = ref_pos.shape[1]
    for j in range(3):
        ep[wiping.E_DESIRED_POS + j] = ref_pos[0, n - 1, j]
    for j in range(4):
        ep[wiping.E_DESIRED_QUAT + j] = ref_quat[0, n - 1, j]
    ep[wiping.E_DESIRED_FORCE] = ref_force[0, n - 1]
    unstable = code != faults.NO_FAULT and code != faults.MAYBE_INSIDE
    truncated = time_s >= min(ep[wiping.E_REF_END], ep[wiping.E_MAX_EPISODE]) - 1e-9
    energy = state[ufic.S_ENERGY]
    valve = 1.0 if energy >= params[ufic.P_EPS] and state[ufic.S_HALTED] == 0.0 else 0.0
    for j in range(3):
        obs[_O_POS + j] = tcp_pos[j]
        obs[_O_DPOS + j] = ep[wiping.E_DESIRED_POS + j]
    mujoco_c._call_void_pp(cfns[C_MAT2QUAT], obs[_O_QUAT:].ctypes.data, tcp_mat.ctypes.data)
    for j in range(6):
        obs[_O_TWIST + j] = out[ufic.O_TWIST + j]
        obs[_O_WRENCH + j] = out[ufic.O_WRENCH + j]
    for j in range(4):
        obs[_O_DQUAT + j] = ep[wiping.E_DESIRED_QUAT + j]
    obs[_O_DFORCE] = ep[wiping.E_DESIRED_FORCE]
    obs[_O_TANK] = energy
    obs[_O_VALVE] = valve
    for j in range(7):
        obs[_O_Q + j] = qpos[j]
        obs[_O_QD + j] = qvel[j]
    steps = out[ufic.O_N]
    f_n = out[ufic.O_FN_SUM] / max(steps, 1.0)
    if unstable:
        for j in range(obs.shape[0]):
            if not np.isfinite(obs[j]):
                obs[j] = 0.0
        reward = _FAULT_REWARD
    else:
        force_term = 0.0
        if f_d > 0:
            force_term = _call_d_dd(cfns[C_POW], abs((f_n - f_d) / max(f_d, 1.0)), 2.0)
        e0, e1, e2 = obs[_O_POS] - obs[_O_DPOS], obs[_O_POS + 1] - obs[_O_DPOS + 1], obs[_O_POS + 2] - obs[_O_DPOS + 2]
        reward = -force_term - (e0 * e0 + e1 * e1 + e2 * e2) / _POS_SCALE2
    drawn = out[ufic.O_DRAWN]
    info[I_TANK] = rows[0, periods.R_TANK]
    info[I_DRAWN] = drawn
    info[I_INJECTED] = a[wiping.ACTION_INJECT]
    refused = state[ufic.S_REFUSED]  # WipingEnv.refused_step_j: the count less the last step's
    info[I_REFUSED] = refused - ep[wiping.E_REFUSED]
    ep[wiping.E_REFUSED] = refused
    info[I_POWER] = drawn / max(steps * params[ufic.P_DT], 1e-12)
    info[I_VALVE] = valve
    info[I_CONTACT] = out[ufic.O_CONTACT_LAST]
    info[I_FORCE] = f_n
    info[I_TIME] = time_s
    info[I_CODE] = code
    info[I_CLOSED] = out[ufic.O_CLOSED]
    info[I_SATURATED] = out[ufic.O_SAT]
    info[I_HALTED] = 1.0 if halted else 0.0
    info[I_HALTED_AT] = ep[wiping.E_HALTED_AT]
    info[I_REWARD] = reward
    info[I_TERMINATED] = 1.0 if unstable else 0.0
    info[I_TRUNCATED] = 1.0 if truncated and not unstable else 0.0


@njit(cache=True, nogil=True)
def _py_max(a, b):
    """Python's ``max(a, b)`` of two floats: ``a`` unless ``b > a`` (NaN and signed zeros as Python)."""
    return b if b > a else a


@njit(cache=True, nogil=True)
def _py_min(a, b):
    return b if b < a else a


@njit(cache=True, nogil=True)
def _tank_begin(cfns, x, tp, a):
    """``TankScheduleEnv._task_begin`` for an action that acts at once (no latency queue): the
    action clipped to its Box (``check_action``'s ``np.minimum(np.maximum(...))``), the
    injection ``max_inject_j * min(max(a, 0), 1) ** 3`` (C's pow, as Python's ``**``), and the
    simulator's action, zeros but the injection."""
    if not x >= tp[TP_LOW]:
        x = tp[TP_LOW]
    if not x <= tp[TP_HIGH]:
        x = tp[TP_HIGH]
    unit = _py_min(_py_max(x, 0.0), 1.0)
    for j in range(a.shape[0]):
        a[j] = 0.0
    a[wiping.ACTION_INJECT] = tp[TP_CAP] * _call_d_dd(cfns[C_POW], unit, tp[TP_EXPONENT])


@njit(cache=True, nogil=True)
def _tank_end(sim_obs, sim_info, board_steps, ts, tp, er, low, high, obs, ti):
    """``TankScheduleEnv._step_end`` and ``_obs`` after its simulator's compiled step, in the
    same arithmetic and order: the episode's state, the reward terms and their sum, the end
    flags and the observation (float32, clipped to its bounds). A pad that may be inside the
    surface is left to Python (``deferred``): the fault is measured there first."""
    code = sim_info[I_CODE]
    if code == faults.MAYBE_INSIDE:
        ti[TI_DEFERRED] = 1.0
        return
    ti[TI_DEFERRED] = 0.0
    ts[TS_STEP] += 1.0
    k = int(ts[TS_STEP])
    n = er.shape[1]
    contact = sim_info[I_CONTACT] > 0.0
    fault = code != faults.NO_FAULT
    touched = ts[TS_TOUCHED] > 0.0
    falling = touched and not contact
    touched = touched or contact
    ts[TS_TOUCHED] = 1.0 if touched else 0.0
    hit = board_steps > 0.0
    if hit:
        ts[TS_HIT] = 1.0
    scored = er[ER_SCORED, k] > 0.0 if k < n else False
    f_d, f_n = tp[TP_FORCE], sim_info[I_FORCE]
    score = (1.0 if contact else 0.0) * _py_max(0.0, 1.0 - abs(f_n - f_d) / f_d)
    tracked = scored and contact and abs(f_n - f_d) <= tp[TP_TOLERANCE] * f_d
    if tracked:
        ts[TS_TRACKED] += 1.0
    if scored:
        ts[TS_SCORED] += 1.0
    tank_j, drawn = sim_info[I_TANK], sim_info[I_DRAWN]
    ts[TS_HELD] += tank_j
    n_scored = ts[TS_N_SCORED]
    ti[TI_TRACK] = tp[TP_W_TRACK] * score / n_scored if scored else 0.0
    ti[TI_ENERGY] = -tp[TP_W_ENERGY] * tank_j * tp[TP_PERIOD]
    ti[TI_FALL] = -tp[TP_W_FALL] * _py_max(drawn, 0.0) if falling else 0.0
    ti[TI_BOARD] = -tp[TP_W_BOARD] if hit else 0.0
    ti[TI_FAULT] = -tp[TP_W_FAULT] if fault else 0.0
    reward = 0.0
    for j in range(TI_TRACK, TI_FAULT + 1):  # reward_total: the terms summed in their order
        reward += ti[j]
    ti[TI_REWARD] = reward
    completed = sim_info[I_TRUNCATED] > 0.0 and not sim_info[I_TERMINATED] > 0.0 and not hit
    terminated = sim_info[I_TERMINATED] > 0.0 or hit or completed
    ti[TI_TERMINATED] = 1.0 if terminated else 0.0
    ti[TI_TRUNCATED] = 0.0
    ti[TI_SCORED] = 1.0 if scored else 0.0
    ti[TI_TRACKED] = 1.0 if tracked else 0.0
    ti[TI_TRACKED_STEPS] = ts[TS_TRACKED]
    ti[TI_HELD_MEAN] = ts[TS_HELD] / max(k, 1)
    ti[TI_HIT] = ts[TS_HIT]
    ti[TI_SUCCESS] = 1.0 if completed and ts[TS_TRACKED] >= tp[TP_COMPLETE] * n_scored else 0.0
    # The observation (TankScheduleEnv._obs), from the simulator's.
    w, x, y, z = sim_obs[_O_DQUAT], sim_obs[_O_DQUAT + 1], sim_obs[_O_DQUAT + 2], sim_obs[_O_DQUAT + 3]
    ax0, ax1, ax2 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    depth = (
        (sim_obs[_O_POS] - sim_obs[_O_DPOS]) * ax0
        + (sim_obs[_O_POS + 1] - sim_obs[_O_DPOS + 1]) * ax1
        + (sim_obs[_O_POS + 2] - sim_obs[_O_DPOS + 2]) * ax2
    )
    descent = sim_obs[_O_TWIST] * ax0 + sim_obs[_O_TWIST + 1] * ax1 + sim_obs[_O_TWIST + 2] * ax2
    cap, now = tp[TP_CAP], min(k, n - 1)
    o = np.empty(TASK_OBS_SIZE)
    o[0] = math.log1p(_py_max(tank_j, 0.0) / tp[TP_ENERGY_SCALE])
    o[1] = drawn / cap
    o[2] = sim_info[I_INJECTED] / cap
    o[3] = f_n / 10.0
    o[4] = f_d / 10.0
    o[5] = _py_min(_py_max((f_n - f_d) / f_d, -3.0), 3.0)
    o[6] = 1.0 if contact else 0.0
    o[7] = sim_info[I_VALVE]
    o[8] = 1.0 if touched else 0.0
    o[9] = er[ER_CONTACT_PHASE, now]
    o[10] = er[ER_SPEED, now] / 0.1
    o[11] = er[ER_SPEED, min(k + 10, n - 1)] / 0.1
    o[12] = er[ER_TURN, now]
    o[13] = descent / 0.1
    o[14] = depth / 0.01
    o[15] = k / (n - 1)
    for j in range(TASK_OBS_SIZE):  # NaN -> 0, float32, np.minimum(np.maximum(o, low), high)
        v = np.float32(0.0 if o[j] != o[j] else o[j])
        if not v >= low[j]:
            v = low[j]
        if not v <= high[j]:
            v = high[j]
        obs[j] = v


# The steady step's few whole-batch operations (PoolCore.step_steady), each one compiled call
# where numpy took one call per check (a microsecond or two each, with the GIL held).
@njit(cache=True)
def _take_actions(actions, into, rotation):
    """Copy the batch of actions into the pool's rows ``into`` and return True, where every
    number is finite and (``rotation``) no action steps the rotation (columns 3-5); else
    False, nothing copied."""
    n, m = actions.shape
    for i in range(n):
        for j in range(m):
            v = actions[i, j]
            if v - v != 0:  # NaN or inf (NaN is unequal to everything)
                return False
            if rotation and 3 <= j < 6 and v != 0:
                return False
    for i in range(n):
        for j in range(m):
            into[i, j] = actions[i, j]
    return True


# The action dtypes _take_actions reads as they are (numba's; the others are cast first).
_TAKE_DTYPES = frozenset(
    np.dtype(t)
    for t in (np.float64, np.float32, np.int64, np.int32, np.int16, np.int8, np.uint64, np.uint32, np.uint16, np.uint8)
)

SCAN_FAULT, SCAN_END, SCAN_DEFERRED, SCAN_TASK_END = 1, 2, 4, 8


@njit(cache=True)
def _scan(info, task_info, tasks):
    """What the Python after a steady step must see to: a fault code or an end among the
    simulators' rows, a deferred or ended task among ``task_info`` (``tasks``), as SCAN_* bits."""
    flags = 0
    for i in range(info.shape[0]):
        if info[i, I_CODE] != faults.NO_FAULT:
            flags |= SCAN_FAULT
        if info[i, I_TERMINATED] + info[i, I_TRUNCATED] != 0.0:
            flags |= SCAN_END
        if tasks:
            if task_info[i, TI_DEFERRED] != 0.0:
                flags |= SCAN_DEFERRED
            elif task_info[i, TI_TERMINATED] != 0.0:
                flags |= SCAN_TASK_END
    return flags


@njit(cache=True)
def _gather(
    rows,
    obs,
    reward_col,
    terminated_col,
    truncated_col,
    same_step,
    observations,
    rewards,
    terminations,
    truncations,
    ended,
):
    """The batched results of a step every env of which was compiled: ``observations``,
    ``rewards``, the end flags and ``ended`` (either) from ``obs`` and ``rows``. Returns how
    many episodes ended, or -1, nothing written, where ``same_step`` and an episode ended (the
    general path's case)."""
    n = rows.shape[0]
    if same_step:
        for i in range(n):
            if rows[i, terminated_col] > 0 or rows[i, truncated_col] > 0:
                return -1
    count = 0
    for i in range(n):
        for j in range(obs.shape[1]):
            observations[i, j] = obs[i, j]
        rewards[i] = rows[i, reward_col]
        te, tr = rows[i, terminated_col] > 0, rows[i, truncated_col] > 0
        terminations[i], truncations[i], ended[i] = te, tr, te or tr
        count += te or tr
    return count


# A global, not a closure variable: numba keys a cached function on its closure's contents,
# and a dispatcher's (its uuid) differs in every process, so the cache would never be hit.
_run_periods = periods.run_periods


def _compile(inlined_sources: str):
    """Cached like ``ufic.run_substeps`` (see there), keyed by the files whose code it runs."""

    @njit(cache=True, nogil=True)
    def run_lane(fns, cfns, table, lane, firsts):
        """The steps of environments ``lane`` (rows of ``table`` whose ``active`` field is 1),
        one after another, without the GIL: the control periods of each (kind 0), or the whole
        step of a Wiping-v0 env (kind 1: begin, periods, end). ``firsts[i]``: the index after
        env i's last period run (``run_periods``'s result: it stops after a period with a fault)."""
        for k in range(lane.shape[0]):
            i = lane[k]
            r = table[i]
            if r[F_ACTIVE] == 0:
                continue
            p, t, nsite = r[F_PERIODS], r[F_TICKS], r[F_NSITE]
            qpos, qvel = carray(_f64_at(r[F_QPOS]), (r[F_NQ],)), carray(_f64_at(r[F_QVEL]), (r[F_NV],))
            site_xpos = carray(_f64_at(r[F_SITE_XPOS]), (nsite, 3))
            site_xmat = carray(_f64_at(r[F_SITE_XMAT]), (nsite, 9))
            ref_pos = carray(_f64_at(r[F_REF_POS]), (p, t, 3))
            ref_quat = carray(_f64_at(r[F_REF_QUAT]), (p, t, 4))
            ref_twist = carray(_f64_at(r[F_REF_TWIST]), (p, t, 6))
            ref_force = carray(_f64_at(r[F_REF_FORCE]), (p, t))
            params = carray(_f64_at(r[F_PARAMS]), (r[F_NPARAMS],))
            state = carray(_f64_at(r[F_STATE]), (r[F_NSTATE],))
            out = carray(_f64_at(r[F_OUT]), (r[F_NOUT],))
            rows = carray(_f64_at(r[F_ROWS]), (p, periods.N_ROW))
            f_d = 0.0
            kind = r[F_KIND]
            if kind == KIND_TANK:
                _tank_begin(
                    cfns,
                    carray(_f64_at(r[F_TASK_ACTION]), (1,))[0],
                    carray(_f64_at(r[F_TASK_PARAMS]), (N_TP,)),
                    carray(_f64_at(r[F_ACTION]), (wiping.ACTION_SIZE,)),
                )
            if kind != KIND_PERIODS:
                a = carray(_f64_at(r[F_ACTION]), (wiping.ACTION_SIZE,))
                ep = carray(_f64_at(r[F_EP]), (wiping.N_EP,))
                n_ref = r[F_REF_LEN]
                f_d = _wiping_begin(
                    a,
                    carray(_f64_at(r[F_LOW]), (wiping.ACTION_SIZE,)),
                    carray(_f64_at(r[F_HIGH]), (wiping.ACTION_SIZE,)),
                    ep,
                    carray(_f64_at(r[F_ALL_POS]), (n_ref, 3)),
                    carray(_f64_at(r[F_ALL_QUAT]), (n_ref, 4)),
                    carray(_f64_at(r[F_ALL_TWIST]), (n_ref, 6)),
                    ref_pos,
                    ref_quat,
                    ref_twist,
                    ref_force,
                    state,
                )
            firsts[i] = _run_periods(
                fns,
                r[F_MODEL],
                r[F_DATA],
                qpos,
                qvel,
                site_xpos,
                site_xmat,
                carray(_f64_at(r[F_SENSOR]), (r[F_NSENSOR],)),
                carray(_f64_at(r[F_QFRC_BIAS]), (r[F_NV],)),
                carray(_f64_at(r[F_CTRL]), (r[F_NU],)),
                carray(_f64_at(r[F_CTRL_MAX]), (7,)),
                carray(_f64_at(r[F_JAC]), (6, r[F_NV])),
                r[F_TCP],
                r[F_FT],
                r[F_TOUCH],
                ref_pos,
                ref_quat,
                ref_twist,
                ref_force,
                carray(_f64_at(r[F_POSTURE]), (7,)),
                params,
                state,
                out,
                carray(_f64_at(r[F_LAST_WRENCH]), (6,)),
                r[F_BOARD],
                carray(_f64_at(r[F_NOISE]), (p, r[F_NOISE_COLS])),
                carray(_i32_at(r[F_WARNINGS]), (r[F_NWARNINGS],)),
                carray(_i64_at(r[F_WATCHED]), (r[F_NWATCHED],)),
                carray(_i32_at(r[F_WARNING_BASE]), (r[F_NWATCHED],)),
                carray(_f64_at(r[F_LIMITS]), (faults.N_LIMITS,)),
                carray(_f64_at(r[F_BOUND]), (r[F_BOUND_NY], r[F_BOUND_NX])),
                0.0,
                0,
                rows,
            )
            if kind != KIND_PERIODS:
                _wiping_end(
                    cfns,
                    f_d,
                    carray(_f64_at(r[F_ACTION]), (wiping.ACTION_SIZE,)),
                    carray(_f64_at(r[F_EP]), (wiping.N_EP,)),
                    rows,
                    ref_pos,
                    ref_quat,
                    ref_force,
                    params,
                    state,
                    out,
                    qpos,
                    qvel,
                    site_xpos[r[F_TCP]],
                    site_xmat[r[F_TCP]],
                    carray(_f64_at(r[F_OBS]), (wiping.OBS_SIZE,)),
                    carray(_f64_at(r[F_INFO]), (N_INFO,)),
                )
            if kind == KIND_TANK:
                _tank_end(
                    carray(_f64_at(r[F_OBS]), (wiping.OBS_SIZE,)),
                    carray(_f64_at(r[F_INFO]), (N_INFO,)),
                    rows[0, ufic.O_BOARD_STEPS],
                    carray(_f64_at(r[F_TASK_STATE]), (N_TS,)),
                    carray(_f64_at(r[F_TASK_PARAMS]), (N_TP,)),
                    carray(_f64_at(r[F_TASK_ROWS]), (N_ER, r[F_TASK_LEN])),
                    carray(_f32_at(r[F_TASK_LOW]), (TASK_OBS_SIZE,)),
                    carray(_f32_at(r[F_TASK_HIGH]), (TASK_OBS_SIZE,)),
                    carray(_f32_at(r[F_TASK_OBS]), (TASK_OBS_SIZE,)),
                    carray(_f64_at(r[F_TASK_INFO]), (N_TI,)),
                )
        inlined_sources  # noqa: B018 -- referenced, so that it is part of the cache key

    return run_lane


run_lane = _compile(ufic.source_digest(ufic, tank, mujoco_c, linalg, faults, periods, wiping))


# Wiping-v0's info keys in WipingEnv._get_info's order, and those that are numbers of its
# compiled info row, by dtype: PoolCore.merge_infos builds each dtype's arrays at once.
_WIPING_COLUMNS = (
    ("tank_energy", I_TANK, np.float64),
    ("energy_drawn", I_DRAWN, np.float64),
    ("energy_injected", I_INJECTED, np.float64),
    ("energy_refused", I_REFUSED, np.float64),
    ("power", I_POWER, np.float64),
    ("valve", I_VALVE, np.bool_),
    ("contact", I_CONTACT, np.bool_),
    ("normal_force", I_FORCE, np.float64),
    ("time_s", I_TIME, np.float64),
    ("unstable", I_TERMINATED, np.bool_),
    ("fault", None, object),
    ("valve_closed_steps", I_CLOSED, np.int64),
    ("saturated_steps", I_SATURATED, np.int64),
    ("halted", I_HALTED, np.bool_),
    ("halted_at_s", I_HALTED_AT, None),
)
_WIPING_KEYS = tuple(key for key, _, _ in _WIPING_COLUMNS)
_WIPING_MASKS = tuple(f"_{key}" for key in _WIPING_KEYS)
_WIPING_BLOCKS = tuple(
    (
        kind,
        tuple(key for key, _, k in _WIPING_COLUMNS if k is kind),
        np.array([c for _, c, k in _WIPING_COLUMNS if k is kind], dtype=np.int64),
    )
    for kind in (np.float64, np.bool_, np.int64)
)


def _halted_at_array(values: np.ndarray) -> np.ndarray:
    """Gymnasium's batched ``halted_at_s`` of every env's compiled step (NaN: not halted, None in
    an env's info): its dtype is the first env's value's, so floats (None becoming NaN) where
    env 0 has halted, else objects (None where not halted)."""
    if values[0] == values[0]:
        return values.copy()
    array = np.full(len(values), None, dtype=object)
    if (values == values).any():
        array[:] = [None if v != v else v for v in values.tolist()]
    return array


def _shared_mask(snapshot: list, key: str) -> np.ndarray:
    """Every key's mask of a step where every env has every key: one array, as the eager merge."""
    if snapshot[1] is None:
        snapshot[1] = np.ones(len(snapshot[0]), dtype=np.bool_)
    return snapshot[1]


def _wiping_value(snapshot: list, key: str) -> np.ndarray:
    """Key ``key`` of :meth:`PoolCore.merge_infos` (every env compiled, none faulted) from the
    step's info rows ``snapshot[0]``."""
    column, kind = _WIPING_SPEC[key]
    rows = snapshot[0]
    if kind is object:  # fault: None for every env
        return np.full(len(rows), None, dtype=object)
    if kind is None:
        return _halted_at_array(rows[:, I_HALTED_AT])
    return rows[:, column].astype(kind)


_WIPING_SPEC = {key: (column, kind) for key, column, kind in _WIPING_COLUMNS}
# The eager merge's key order: the number blocks, fault, halted_at_s, then the masks.
_WIPING_LAZY = {
    **{key: _wiping_value for _, keys, _ in _WIPING_BLOCKS for key in keys},
    "fault": _wiping_value,
    "halted_at_s": _wiping_value,
    **dict.fromkeys(_WIPING_MASKS, _shared_mask),
}
_WIPING_ORDER = tuple(_WIPING_LAZY)


def _task_value(snapshot: list, key: str) -> np.ndarray:
    """Key ``key`` of :meth:`PoolCore.merge_task_infos` (every env compiled, none faulted) from
    the step's rows: ``snapshot`` is [simulator rows, task rows, mask, the envs' episode infos,
    the pool]."""
    core: PoolCore = snapshot[4]
    source, column, kind = core._task_spec[key]
    n = len(snapshot[0])
    if source == "fault":
        return np.full(n, None, dtype=object)
    if source == "episode":
        episodes, cache = snapshot[3], core._episode_cache
        held = cache["episodes"]
        if held is None or any(a is not b for a, b in zip(held, episodes)):  # an episode changed
            cache.clear()
            cache["episodes"] = episodes
        array = cache.get(key)
        if array is None:
            values = [episode[key] for episode in episodes]
            array = empty_info_array(values[0], n)
            if array.dtype != object and is_numeric_info(values[0]):
                array[:] = values
            else:
                for i, value in enumerate(values):
                    array[i] = value
            cache[key] = array
        return array.copy()
    values = snapshot[0 if source == "sim" else 1][:, column]
    return (values != 0.0) if kind is np.bool_ else values.astype(kind)


def _task_mask(snapshot: list, key: str) -> np.ndarray:
    if snapshot[2] is None:
        snapshot[2] = np.ones(len(snapshot[0]), dtype=np.bool_)
    return snapshot[2]


# TankSchedule-v1's info keys read from the simulator's compiled info row and the task's own
# (tmskills.tasks.tank_schedule.TankScheduleEnv._info); the others stay the same through the
# episode (``episode_info``), but ``fault``.
_TASK_SIM_COLUMNS = {
    "tank_energy": I_TANK,
    "energy_drawn": I_DRAWN,
    "energy_injected": I_INJECTED,
    "energy_refused": I_REFUSED,
    "power": I_POWER,
    "valve": I_VALVE,
    "contact": I_CONTACT,
    "normal_force": I_FORCE,
    "valve_closed_steps": I_CLOSED,
    "time_s": I_TIME,
}
_TASK_TERMS = TASK_INFO_FIELDS[TI_TRACK : TI_FAULT + 1]
_TASK_COLUMNS = {
    **{key: TI_TRACK + k for k, key in enumerate(_TASK_TERMS)},
    "scored": TI_SCORED,
    "tracked": TI_TRACKED,
    "tracked_steps": TI_TRACKED_STEPS,
    "held_energy_mean": TI_HELD_MEAN,
    "hit_board": TI_HIT,
    "is_success": TI_SUCCESS,
}


# ------------------------------------------------------------------ each id's two halves
def _physics_of(env) -> tuple[Callable, Callable]:
    """How the pool steps ``env`` (unwrapped): ``begin(action) -> (job, done)`` (job None: the
    physics ran in Python and ``done`` is the step's result) and ``end(job, first)``."""
    from tmskills.tasks.tank_schedule import TankScheduleEnv
    from tmskills.tasks.wipe_dirt import WipeDirtEnv

    if isinstance(env, WipeDirtEnv):

        def begin(action):
            pos, quat, twist, force = env._step_begin(action)
            sim = env.sim
            job = sim._periods_job(pos, quat, twist, force, env.repeat, 0.0)
            if job is None:
                return None, env._step_end(*sim.advance_periods(pos, quat, twist, force, env.repeat))
            return job, None

        def end(job, first):
            return env._step_end_rows(*job.sim._periods_rows(job, first))

        return begin, end

    if isinstance(env, (WipingEnv, TankScheduleEnv)):
        task = isinstance(env, TankScheduleEnv)
        owner: Any = env  # the task (its _step_end takes the simulator's result) or the simulator

        def begin(action):
            pos, quat, twist, inject_j = owner._step_begin(action)
            sim: WipingEnv = owner.sim if task else owner
            job = sim._periods_job(pos, quat, twist, sim._force_buf, 1, inject_j)
            if job is None:
                done = sim._step_end(*sim._advance(pos, quat, twist, sim._force_buf, inject_j))
                return None, owner._step_end(done) if task else done
            return job, None

        def end(job, first):
            sim = job.sim
            stats, _, fault = sim._periods_finish(job, first)
            done = sim._step_end(stats[0], fault)
            return owner._step_end(done) if task else done

        return begin, end

    raise ValueError(
        f"the pool steps tmskills/Wiping-v0, WipeDirt-v1 and TankSchedule-v1 "
        f"environments, got {type(env).__name__}: use tmskills.envs.vector.ThreadVectorEnv"
    )


_PASSED = (OrderEnforcing, PassiveEnvChecker)  # wrappers whose step the pool may skip


def _time_limit(env: gym.Env) -> TimeLimit | None:
    """``env``'s TimeLimit, refusing any wrapper whose step the pool would skip."""
    limit, e = None, env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, TimeLimit):
            limit = e
        elif not isinstance(e, _PASSED):
            raise ValueError(
                f"the pool steps the environment itself, so the wrapper {type(e).__name__} "
                f"would be skipped: wrap the vector env instead, or use ThreadVectorEnv"
            )
        e = e.env
    return limit


def check_counts(num_envs, threads) -> tuple[int, int | None]:
    """``num_envs`` in [1, MAX_ENVS] and ``threads`` None or >= 1, each refused in one line."""
    for name, value, low in (("num_envs", num_envs, 1), ("threads", threads, 1)):
        if value is None and name == "threads":
            continue
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be a whole number, got {value!r}")
        high = MAX_ENVS if name == "num_envs" else None
        if value < low or (high is not None and value > high):
            bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
            raise ValueError(f"{name} must be {bound}, got {value}")
    return int(num_envs), None if threads is None else int(threads)


class PoolCore:
    """The three phases of a pooled step (module docstring) for ``envs`` (each as ``gym.make``
    gives it: TimeLimit, OrderEnforcing and PassiveEnvChecker are allowed, and the pool counts
    the TimeLimit's steps itself), the physics on ``workers``' lanes.

    A ``Wiping-v0`` env's whole step is compiled (kind 1: :func:`_wiping_begin`, the periods,
    :func:`_wiping_end`), its observation and info numbers written into :attr:`obs` and
    :attr:`info`; a ``TankSchedule-v1`` env's too (kind 2: :func:`_tank_begin` before its
    simulator's, :func:`_tank_end` after, into :attr:`task_obs` and :attr:`task_info`). The step
    of an env with a rotation offset, a moving surface, recorded ticks or a viewer window, a
    task action waiting in a latency queue, and ``WipeDirt-v1``'s halves, run in Python around
    the compiled periods."""

    def __init__(self, envs: Sequence[gym.Env], workers):
        self.envs = list(envs)
        self.limits = [_time_limit(env) for env in self.envs]
        self.halves = [_physics_of(env.unwrapped) for env in self.envs]
        n, lanes = len(self.envs), workers.n_lanes
        self._workers = workers
        self.table = np.zeros((n, N_FIELDS), dtype=np.int64)
        self.firsts = np.zeros(n, dtype=np.int64)
        self._lanes = [np.arange(k, n, lanes, dtype=np.int64) for k in range(lanes)]
        self._lane_s = [0.0] * lanes  # lists, not arrays: a small array's sum is microseconds
        self._jobs: list = [None] * n
        self._row_keys: list = [None] * n
        # Envs whose whole step can be compiled (a plain WipingEnv: no moving surface, no tick
        # record, no viewer); per step, a rotation offset sends one to Python.
        # WipingEnv and the task envs: the pool reads their private halves (_step_end, _guard, ...)
        self.units: list[Any] = [env.unwrapped for env in self.envs]
        self.fast = [self.compiles(env) for env in self.units]
        # A TankSchedule-v1 env's simulator step is compiled too where it can be (its own
        # bookkeeping stays Python): env i's simulator this step, and whether it is a task's.
        from tmskills.tasks.tank_schedule import TankScheduleEnv

        self.tasks = [type(env) is TankScheduleEnv for env in self.units]
        self.task_fast = [task and self.task_fits(env) for task, env in zip(self.tasks, self.units)]
        self.sims = list(self.units)
        self.any_wiping = any(self.fast)
        self.faulted = False
        self.actions = np.zeros((n, wiping.ACTION_SIZE))
        self.obs = np.zeros((n, wiping.OBS_SIZE))
        self.info = np.zeros((n, N_INFO))
        self.faults: list = [None] * n  # the fault text of each compiled step (None: none)
        # TankSchedule-v1's whole step compiled (kind 2): its action, observation and numbers,
        # and the envs whose last step left their results there (:meth:`task_result_of`).
        self.task_actions = np.zeros((n, 1))
        self.task_obs = np.zeros((n, TASK_OBS_SIZE), dtype=np.float32)
        self.task_info = np.zeros((n, N_TI))
        self.task_compiled: list[int] = []
        self._task_fields: list = [None] * n
        self._task_keys: tuple | None = None
        # steps, wall time of the pooled steps, of their physics phase, and the physics' own
        # time summed over lanes (what one core would take): the serial share is measured.
        # ``serial_cpu_s``: CPU time of the calling thread in the vector steps less its own lane's
        # physics (the GIL-held share, measured on a thread's clock: a shared machine's waits
        # do not count); ``physics_cpu_s``: the lanes' physics, on their threads' clocks.
        self.timing = {
            "steps": 0,
            "step_s": 0.0,
            "physics_wall_s": 0.0,
            "physics_work_s": 0.0,
            "serial_cpu_s": 0.0,
            "physics_cpu_s": 0.0,
            "compiled_steps": 0,
            "steady_steps": 0,  # vector steps taken by step_steady
        }
        self._lane_cpu = [0.0] * lanes
        # The threads' CPU clocks (serial_cpu_s, physics_cpu_s) cost a system call each (two per
        # lane and two more per vector step): read only where the serial share is measured
        # (scripts/bench_env.py turns them on).
        self.cpu_clocks = False
        self._clock = (0.0, 0.0)
        # The steady step (:meth:`step_steady`): what each env's compiled row was set up under
        # (None: not set up, or stepped otherwise since), every env of one compiled kind.
        self._steady: list = [None] * n
        self._all_active = False  # every row's active field 1 (as the steady step leaves them)
        self.uniform = "wiping" if all(self.fast) else "task" if all(self.task_fast) else None
        self._every = list(range(n))
        self._timed = [(i, limit) for i, limit in enumerate(self.limits) if limit is not None]
        self._task_lazy: dict | None = None  # TankSchedule-v1's lazy info builders, per key
        self._task_spec: dict = {}
        self._task_lazy_order: tuple = ()
        self._episode_cache: dict = {"episodes": None}

    @staticmethod
    def compiles(env) -> bool:
        """Whether ``env``'s whole step can be compiled: a plain ``WipingEnv`` (not a subclass,
        whose methods the compiled step would skip) without a moving surface, a tick record or a
        viewer."""
        return type(env) is WipingEnv and env._surface_mocap < 0 and not env.record_ticks and env.render_mode != "human"

    def _lane(self, k: int) -> None:
        start = time.perf_counter()
        if self.cpu_clocks:
            cpu = time.thread_time()
            run_lane(mujoco_c.FUNCTIONS, C_FUNCTIONS, self.table, self._lanes[k], self.firsts)
            self._lane_cpu[k] = time.thread_time() - cpu
        else:
            run_lane(mujoco_c.FUNCTIONS, C_FUNCTIONS, self.table, self._lanes[k], self.firsts)
        self._lane_s[k] = time.perf_counter() - start

    def start_clock(self) -> None:
        """Start timing a vector step (its adapter's whole call: :attr:`timing`)."""
        if self.cpu_clocks:
            self._lane_cpu[:] = [0.0] * len(self._lane_cpu)
        self._clock = (time.perf_counter(), time.thread_time() if self.cpu_clocks else 0.0)

    def stop_clock(self) -> None:
        wall, cpu = self._clock
        t = self.timing
        t["step_s"] += time.perf_counter() - wall
        if self.cpu_clocks:
            t["serial_cpu_s"] += time.thread_time() - cpu - self._lane_cpu[0]
            t["physics_cpu_s"] += sum(self._lane_cpu)

    def _compiled_row(self, i: int, env: WipingEnv, job: periods.PeriodsJob) -> None:
        """Point env i's table row at ``job`` and at the env's reference and episode state."""
        key = (id(job), env.reference_version)
        if self._row_keys[i] != key:
            row = row_for(job).copy()
            row[F_KIND] = KIND_WIPING
            row[F_ACTION] = _address(self.actions) + i * self.actions.strides[0]
            row[F_EP] = _address(env._ep)
            row[F_ALL_POS], row[F_ALL_QUAT] = _address(env._ref_pos), _address(env._ref_quat)
            row[F_ALL_TWIST], row[F_REF_LEN] = _address(env._ref_twist), env._ref_pos.shape[0]
            row[F_LOW], row[F_HIGH] = _address(env.action_space.low), _address(env.action_space.high)
            row[F_OBS] = _address(self.obs) + i * self.obs.strides[0]
            row[F_INFO] = _address(self.info) + i * self.info.strides[0]
            self.table[i] = row
            self._row_keys[i] = key
            env._stats_job = (job, self.info[:, I_INJECTED], i)  # its last_stats, when asked for
        self.table[i, F_ACTIVE] = 1

    def _begin_compiled(self, i: int, env: WipingEnv, rotating: bool) -> bool:
        """Set up env i's compiled step; False where it must run in Python (a rotation step or
        offset: ``_reference_slice`` turns each tick's quaternion, which is not compiled)."""
        ep = env._ep
        if (
            rotating
            or env._guard.state != env._guard.RUNNING
            or (ep[wiping.E_HAS_OFFSET] and ep[wiping.E_OFFSET_ROT : wiping.E_OFFSET_ROT + 3].any())
        ):
            return False
        noisy = env.ft_noise_n > 0
        job = self._jobs[i]
        if job is None or job.sim is not env or job.n_periods != 1 or (job.noise.shape[1] > 0) != noisy:
            job = periods.job_for(env, 1, noisy, wiping._WARNINGS)
        if noisy:
            job.noise[:] = env.np_random.normal(0.0, env.ft_noise_n, env.substeps).reshape(job.noise.shape)
        if job.warning_source is not env._warning_counts:
            job.warning_base[:] = job.warning_source = env._warning_counts
        if job.limits_source is not env._fault_limits:
            job.limits[:] = job.limits_source = env._fault_limits
        self._jobs[i] = job
        self._compiled_row(i, env, job)
        return True

    def _end_compiled(self, compiled: Sequence[int]) -> None:
        """The Python left of the compiled steps: a pad maybe inside the surface measured
        exactly, the episodes' ends, the stats built when asked for."""
        whole = len(compiled) == len(self.units)
        idx = slice(None) if whole else np.asarray(compiled, dtype=np.int64)
        units, faults_ = self.sims, self.faults
        self.faulted = False  # whether a compiled step of this call ended on a fault
        codes = self.info[idx, I_CODE]
        for k in np.flatnonzero(codes != faults.NO_FAULT).tolist() if codes.any() else ():
            i = compiled[k]
            info, code = self.info[i], int(self.info[i, I_CODE])
            fault = faults_[i] = units[i]._fault_message(code)
            self.faulted = self.faulted or fault is not None
            if code == faults.MAYBE_INSIDE and fault is not None:
                self.obs[i] = np.nan_to_num(self.obs[i], nan=0.0, posinf=0.0, neginf=0.0)
                info[I_REWARD], info[I_TERMINATED], info[I_TRUNCATED] = _FAULT_REWARD, 1.0, 0.0
        ends = self.info[idx, I_TERMINATED] + self.info[idx, I_TRUNCATED]
        for k in np.flatnonzero(ends).tolist() if ends.any() else ():
            units[compiled[k]]._guard.ended()

    def fault_texts(self, compiled: Sequence[int]) -> list:
        """The compiled steps' fault texts (None: no fault)."""
        return [self.faults[i] if self.info[i, I_CODE] != faults.NO_FAULT else None for i in compiled]

    def info_of(self, i: int, row: list | None = None) -> dict:
        """Env i's info of its last compiled step, as ``WipingEnv.step`` returns it (``row``:
        its info row as a list, where the caller has it)."""
        if row is None:
            row = self.info[i].tolist()
        fault = self.faults[i] if row[I_CODE] != faults.NO_FAULT else None
        halted_at = row[I_HALTED_AT]
        return {
            "tank_energy": row[I_TANK],
            "energy_drawn": row[I_DRAWN],
            "energy_injected": row[I_INJECTED],
            "energy_refused": row[I_REFUSED],
            "power": row[I_POWER],
            "valve": bool(row[I_VALVE]),
            "contact": bool(row[I_CONTACT]),
            "normal_force": row[I_FORCE],
            "time_s": row[I_TIME],
            "unstable": fault is not None,
            "fault": fault,
            "valve_closed_steps": int(row[I_CLOSED]),
            "saturated_steps": int(row[I_SATURATED]),
            "halted": bool(row[I_HALTED]),
            "halted_at_s": None if halted_at != halted_at else halted_at,
        }

    def result_of(self, i: int, row: list | None = None) -> tuple:
        """Env i's compiled step as ``step`` returns it: (obs, reward, terminated, truncated, info)
        (``row``: its info row as a list, where the caller has it)."""
        if row is None:
            row = self.info[i].tolist()
        return (
            self.obs[i].copy(),
            row[I_REWARD],
            bool(row[I_TERMINATED]),
            bool(row[I_TRUNCATED]),
            self.info_of(i, row),
        )

    def step(self, actions: np.ndarray, which: Sequence[int]) -> tuple[dict[int, tuple], list[int]]:
        """Step envs ``which`` with their rows of ``actions`` (checked: see :func:`check_actions`).
        Returns ``{i: (obs, reward, terminated, truncated, info)}`` of the envs stepped in
        Python and the envs whose compiled step left its results in :attr:`obs` and :attr:`info`
        (:meth:`result_of`). An env whose action holds NaN or inf is not stepped: its episode
        ends as a fault (obs None)."""
        results: dict[int, tuple] = {}
        compiled: list[int] = []
        table, jobs, fast, units = self.table, self._jobs, self.fast, self.units
        table[:, F_ACTIVE] = 0
        self._all_active = False
        n = len(units)
        finite = np.isfinite(actions.reshape(n, -1)).all(axis=1).tolist()
        if self.any_wiping:
            self.actions[:] = actions
            rotating = cast("list[bool]", self.actions[:, 3:6].any(axis=1).tolist())
        tasks, sims, tasked, task_compiled = self.tasks, self.sims, [], []
        steady = self._steady
        for i in which:
            env = units[i]
            steady[i] = None
            if not finite[i]:
                env._guard.ended()
                results[i] = (None, 0.0, True, False, {"fault": NAN_ACTION, "unstable": True})
                continue
            if fast[i] and self._begin_compiled(i, env, rotating[i]):
                compiled.append(i)
                if not env.ft_noise_n > 0:
                    steady[i] = (env, env._warning_counts, env._fault_limits, env._guard)
                continue
            if tasks[i]:
                sim = sims[i] = env.sim
                if self.compiles(sim):
                    if self.task_fast[i] and self._task_compiles(env) and self._begin_compiled(i, sim, False):
                        self._task_row(i, env, actions[i])
                        compiled.append(i)
                        task_compiled.append(i)
                        if not sim.ft_noise_n > 0:
                            steady[i] = (sim, sim._warning_counts, sim._fault_limits, env._guard)
                        continue
                    self.actions[i] = env._task_begin(actions[i])
                    if self._begin_compiled(i, sim, False):
                        compiled.append(i)
                        tasked.append(i)
                        continue
                    results[i] = env._step_end(sim.step(self.actions[i]))  # raises ResetNeeded
                    continue
            job, done = self.halves[i][0](actions[i])
            if job is None:
                results[i] = done
                continue
            jobs[i] = job
            table[i] = row_for(job)
            self._row_keys[i] = None
        physics = time.perf_counter()
        if len(results) < len(which):
            self._lane_s[:] = [0.0] * len(self._lane_s)
            self._workers.each_lane(self._lane)
        after = time.perf_counter()
        n_compiled = len(compiled)
        if compiled:
            self._end_compiled(compiled)
        for i in tasked:  # the tasks' own halves after their simulators' compiled steps
            results[i] = units[i]._step_end(self.result_of(i))
        task_info = self.task_info
        for i in task_compiled:
            if task_info[i, TI_DEFERRED]:  # the pad maybe inside: the task's half in Python
                results[i] = units[i]._step_end(self.result_of(i))
            elif task_info[i, TI_TERMINATED]:
                units[i]._guard.ended()
        stepped_tasks = bool(tasked or task_compiled)
        self.task_compiled = task_compiled = [i for i in task_compiled if i not in results]
        if stepped_tasks:  # (before the filter: every task's half may have gone to Python)
            done_tasks = set(task_compiled)
            compiled = [i for i in compiled if i not in results and i not in done_tasks]
        done = set(compiled)
        done.update(task_compiled)
        for i in which:
            if i not in results and i not in done:
                results[i] = self.halves[i][1](jobs[i], int(self.firsts[i]))
        for i in which:
            limit = self.limits[i]
            if limit is not None:
                # gymnasium's TimeLimit declares its counter None (until its reset): an int here
                limit._elapsed_steps += 1  # type: ignore[operator, assignment]
                if limit._elapsed_steps >= limit._max_episode_steps:  # type: ignore[operator]
                    if i in results:
                        obs, reward, terminated, _, info = results[i]
                        results[i] = (obs, reward, terminated, True, info)
                    elif tasks[i]:
                        task_info[i, TI_TRUNCATED] = 1.0
                    else:
                        self.info[i, I_TRUNCATED] = 1.0
        t = self.timing
        t["steps"] += 1
        t["physics_wall_s"] += after - physics
        t["physics_work_s"] += sum(self._lane_s)
        t["compiled_steps"] += n_compiled
        return results, compiled

    def step_steady(self, actions: np.ndarray) -> tuple[dict[int, tuple], list[int]] | None:
        """:meth:`step` of every env where nothing has changed since each env's last step but
        its state arrays (the common step: no reset, end, rotation, noise or fault between),
        with no Python per env before the physics but a check that its compiled row still
        holds; None, nothing done, where any env needs :meth:`step`. The same results.

        The check: the env (a task's simulator) is the one the row was set up for, its episode
        still running, no F/T noise (drawn in Python), and the fault limits and warning counts
        the row copied still the env's (every reset makes new ones: a reset, which may change
        the reference, the skill, the simulator's episode and a task's latency, is seen so)."""
        kind = self.uniform
        if kind is None:
            return None
        task = kind == "task"
        if actions.dtype not in _TAKE_DTYPES:  # float16, longdouble, another byte order: as numpy casts
            actions = actions.astype(np.float64)
        if not _take_actions(actions, self.task_actions if task else self.actions, not task):
            return None
        running = EpisodeGuard.RUNNING
        if task:
            for env, s in zip(self.units, self._steady):
                if s is None:
                    return None
                sim, counts, limits, guard = s
                if (
                    env.sim is not sim
                    or sim._warning_counts is not counts
                    or sim._fault_limits is not limits
                    or guard.state != running
                    or sim.ft_noise_n > 0
                ):
                    return None
        else:
            for s in self._steady:
                if s is None:
                    return None
                env, counts, limits, guard = s  # a Wiping-v0 env is its own simulator
                if (
                    env._warning_counts is not counts
                    or env._fault_limits is not limits
                    or guard.state != running
                    or env.ft_noise_n > 0
                ):
                    return None
        if not self._all_active:
            self.table[:, F_ACTIVE] = 1
            self._all_active = True
        physics = time.perf_counter()
        self._workers.each_lane(self._lane)
        after = time.perf_counter()
        every = self._every
        flags = _scan(self.info, self.task_info, task)
        self.faulted = False
        if flags & (SCAN_FAULT | SCAN_END):
            self._end_compiled(every)
        results: dict[int, tuple] = {}
        compiled: list[int] = every
        if task:
            if flags & (SCAN_DEFERRED | SCAN_TASK_END):
                units, task_info = self.units, self.task_info
                for i in every:
                    if task_info[i, TI_DEFERRED] and not self._false_alarm_task_end(i):
                        results[i] = units[i]._step_end(self.result_of(i))  # a fault: the task's half in Python
                    elif task_info[i, TI_TERMINATED]:
                        units[i]._guard.ended()
            self.task_compiled = [i for i in every if i not in results] if results else every
            compiled = []
        self._count_limits(results, self.task_info if task else None)
        t = self.timing
        t["steps"] += 1
        t["physics_wall_s"] += after - physics
        t["physics_work_s"] += sum(self._lane_s)
        t["compiled_steps"] += len(every)
        t["steady_steps"] += 1
        return results, compiled

    def _false_alarm_task_end(self, i: int) -> bool:
        """Env i's task half compiled after all, where its simulator's step left it to Python
        (a pad maybe inside the surface) and the depth, measured exactly by
        :meth:`_end_compiled`, ruled the fault out: :func:`_tank_end` on the simulator's row as
        it reads without the alarm (the task's Python half, ``_step_end``, then sees no fault
        either). False, nothing done, where the fault is real."""
        if self.faults[i] is not None:
            return False
        env, row = self.units[i], self.info[i].copy()
        row[I_CODE] = faults.NO_FAULT
        space = env.observation_space
        _tank_end(
            self.obs[i],
            row,
            self._jobs[i].rows[0, ufic.O_BOARD_STEPS],
            env._ts,
            env._tp,
            env.episode_rows,
            space.low,
            space.high,
            self.task_obs[i],
            self.task_info[i],
        )
        return True

    def _count_limits(self, results: dict, task_info: np.ndarray | None) -> None:
        """Every env's TimeLimit counts the step (the pool steps the env under it): one that
        reaches its limit truncates (in ``results`` or the compiled rows)."""
        for i, limit in self._timed:
            # gymnasium's TimeLimit declares its counter None (until its reset): an int here
            elapsed = limit._elapsed_steps = limit._elapsed_steps + 1  # type: ignore[operator, assignment]
            if elapsed >= limit._max_episode_steps:
                if i in results:
                    obs, reward, terminated, _, info = results[i]
                    results[i] = (obs, reward, terminated, True, info)
                elif task_info is not None:
                    task_info[i, TI_TRUNCATED] = 1.0
                else:
                    self.info[i, I_TRUNCATED] = 1.0

    @staticmethod
    def _task_compiles(env) -> bool:
        """Whether a ``TankScheduleEnv``'s own halves can run compiled this step: its episode
        running, its action acting at once (no latency queue) and its episode's rows made."""
        return env._guard.state == env._guard.RUNNING and not env._delay._queue and env.episode_rows is not None

    @staticmethod
    def task_fits(env) -> bool:
        """Whether a ``TankScheduleEnv``'s observation is the compiled step's (16 float32s)."""
        space = env.observation_space
        return space.shape == (TASK_OBS_SIZE,) and space.low.dtype == np.float32 and space.low.flags.c_contiguous

    def _task_row(self, i: int, env, action) -> None:
        """Env i's row as a TankSchedule-v1 step (kind 2) on its simulator's compiled row."""
        rows = env.episode_rows
        fields = self._task_fields[i]
        if fields is None or fields[0] is not rows:
            values = (
                _address(self.task_actions) + i * self.task_actions.strides[0],
                _address(env._ts),
                _address(env._tp),
                _address(rows),
                rows.shape[1],
                _address(env.observation_space.low),
                _address(env.observation_space.high),
                _address(self.task_obs) + i * self.task_obs.strides[0],
                _address(self.task_info) + i * self.task_info.strides[0],
            )
            fields = self._task_fields[i] = (rows, np.array(values, dtype=np.int64))
        self.table[i, F_TASK_ACTION:] = fields[1]
        self.table[i, F_KIND] = KIND_TANK
        self.task_actions[i, 0] = action[0]

    def task_info_of(self, i: int) -> dict:
        """Env i's info of its last compiled TankSchedule-v1 step, as its ``step`` returns it."""
        t = self.task_info[i].tolist()
        terms = dict(zip(_TASK_TERMS, t[TI_TRACK : TI_FAULT + 1]))
        return self.units[i]._info(self.info_of(i), terms, bool(t[TI_SCORED]), bool(t[TI_TRACKED]), bool(t[TI_SUCCESS]))

    def task_result_of(self, i: int) -> tuple:
        """Env i's compiled TankSchedule-v1 step as ``step`` returns it."""
        t = self.task_info[i]
        return (
            self.task_obs[i].copy(),
            float(t[TI_REWARD]),
            bool(t[TI_TERMINATED]),
            bool(t[TI_TRUNCATED]),
            self.task_info_of(i),
        )

    def merge_task_infos(self, infos: dict, which: Sequence[int]) -> dict:
        """Gymnasium's batched infos of the ``which`` envs' compiled TankSchedule-v1 steps: the
        same arrays, dtypes and masks as ``VectorEnv._add_info`` env by env, built per vector
        step by a few array operations on :attr:`info` and :attr:`task_info` (one block of
        columns per source and type), and the episode's own values (each env's
        ``episode_info``, the same through an episode) kept between steps until an env's
        episode changes."""
        n = len(self.envs)
        if self._task_keys is None:
            self._task_keys = self._task_plan(self.task_info_of(which[0]))
        blocks, episode_keys, cache = self._task_keys
        whole = len(which) == n
        idx = slice(None) if whole else np.asarray(which, dtype=np.int64)
        mask = np.ones(n, dtype=np.bool_) if whole else np.zeros(n, dtype=np.bool_)
        mask[idx] = True
        merged: dict = {}
        for source, kind, keys, columns in blocks:
            rows = (self.info if source == "sim" else self.task_info)[idx][:, columns].T
            if kind is np.bool_:
                rows = rows != 0.0
            if whole:
                block = rows.astype(kind, order="C")
            else:
                block = np.zeros((len(keys), n), dtype=kind)
                block[:, idx] = rows
            merged.update(zip(keys, block))
        fault = np.full(n, None, dtype=object)
        if self.faulted:
            fault[idx] = self.fault_texts(which)
        merged["fault"] = fault
        units = self.units
        stamp = (tuple(which), tuple(id(units[i].episode_info) for i in which))
        if cache.get("stamp") != stamp:  # an episode changed: its values again, key by key
            cache.clear()
            cache["stamp"] = stamp
            for key in episode_keys:
                values = [units[i].episode_info[key] for i in which]
                array = empty_info_array(values[0], n)
                if array.dtype != object and is_numeric_info(values[0]):
                    array[idx] = values
                else:
                    for i, value in zip(which, values):
                        array[i] = value
                cache[key] = array
        for key in episode_keys:
            merged[key] = cache[key].copy()
        if not infos and whole:  # the common case: every key's array new, one mask for all
            for key in self._task_order:
                infos[key], infos[f"_{key}"] = merged[key], mask
            return infos
        for key in self._task_order:
            array = merged[key]
            old = infos.get(key)
            if old is not None:  # another source's values for other envs (not in practice)
                old[idx] = array[idx]
                infos[f"_{key}"][idx] = True
                continue
            infos[key], infos[f"_{key}"] = array, mask if whole else mask.copy()
        return infos

    def _task_plan(self, prototype: dict) -> tuple:
        """How :meth:`merge_task_infos` builds each key of a TankSchedule-v1 info like
        ``prototype``: blocks of (source, dtype, keys, columns), the episode's keys, a cache."""
        groups: dict = {}
        episode_keys = []
        for key, value in prototype.items():
            kind = {bool: np.bool_, int: np.int64, float: np.float64}.get(type(value))
            if key in _TASK_SIM_COLUMNS and kind is not None:
                groups.setdefault(("sim", kind), []).append((key, _TASK_SIM_COLUMNS[key]))
            elif key in _TASK_COLUMNS and kind is not None:
                groups.setdefault(("task", kind), []).append((key, _TASK_COLUMNS[key]))
            elif key != "fault":
                episode_keys.append(key)
        blocks = [
            (source, kind, [k for k, _ in pairs], np.array([c for _, c in pairs], dtype=np.int64))
            for (source, kind), pairs in groups.items()
        ]
        self._task_order = tuple(prototype)
        return blocks, tuple(episode_keys), {}

    def lazy_infos(self) -> LazyInfos:
        """``merge_infos({}, every env, mixed=False)`` of a step where every env's whole step was
        compiled and none faulted, each key's array built when it is read (from a copy of
        :attr:`info`: the next step does not change it)."""
        return LazyInfos(_WIPING_LAZY, [self.info.copy(), None], _WIPING_ORDER)

    def lazy_task_infos(self) -> LazyInfos:
        """``merge_task_infos({}, every env)`` of a step where every env's TankSchedule-v1 step
        was compiled and none faulted, each key's array built when it is read."""
        if self._task_lazy is None:
            if self._task_keys is None:
                self._task_keys = self._task_plan(self.task_info_of(0))
            blocks, episode_keys, _ = self._task_keys
            spec: dict = {key: ("episode", None, None) for key in episode_keys}
            spec["fault"] = ("fault", None, object)
            for source, kind, keys, columns in blocks:
                spec.update({key: (source, int(c), kind) for key, c in zip(keys, columns.tolist())})
            self._task_spec = spec
            self._task_lazy = {}
            for key in self._task_order:
                self._task_lazy[key], self._task_lazy[f"_{key}"] = _task_value, _task_mask
            self._task_lazy_order = tuple(self._task_lazy)
        episodes = tuple([env.episode_info for env in self.units])
        snapshot = [self.info.copy(), self.task_info.copy(), None, episodes, self]
        return LazyInfos(self._task_lazy, snapshot, self._task_lazy_order)

    def merge_infos(self, infos: dict, compiled: Sequence[int], mixed: bool) -> dict:
        """Gymnasium's batched infos of the ``compiled`` envs' steps, from :attr:`info`: an array
        and a mask per key, as ``VectorEnv._add_info`` builds them from each env's dict (other
        envs' infos are added to the same arrays after). ``mixed``: other envs' infos follow."""
        n = len(self.envs)
        whole = len(compiled) == n
        if whole and not self.faulted and not mixed:  # the common case, said once
            rows, mask = self.info, np.ones(n, dtype=np.bool_)
            for kind, keys, cols in _WIPING_BLOCKS:
                infos.update(zip(keys, rows[:, cols].T.astype(kind, order="C")))
            infos["fault"] = np.full(n, None, dtype=object)
            infos["halted_at_s"] = _halted_at_array(rows[:, I_HALTED_AT])
            infos.update(dict.fromkeys(_WIPING_MASKS, mask))
            return infos
        idx = slice(None) if whole else np.asarray(compiled, dtype=np.int64)
        rows = self.info if whole else self.info[idx]
        mask = np.ones(n, dtype=np.bool_) if whole else np.zeros(n, dtype=np.bool_)
        mask[idx] = True
        # One block per dtype of the columns that are plain numbers (one array operation each).
        arrays: dict[str, np.ndarray] = {}
        for kind, keys, cols in _WIPING_BLOCKS:
            block = rows[:, cols].T.astype(kind, order="C") if whole else np.zeros((len(keys), n), dtype=kind)
            if not whole:
                block[:, idx] = rows[:, cols].T
            arrays.update(zip(keys, block))
        for key in _WIPING_KEYS:
            if key == "fault":
                array = np.full(n, None, dtype=object)
                if self.faulted:
                    array[idx] = self.fault_texts(compiled)
            elif key == "unstable" and self.faulted:
                array = np.zeros(n, dtype=np.bool_)
                array[idx] = [t is not None for t in self.fault_texts(compiled)]
            elif key == "halted_at_s" and whole and not mixed:
                array = _halted_at_array(rows[:, I_HALTED_AT])
            elif key == "halted_at_s":
                values = rows[:, I_HALTED_AT]
                nan = np.isnan(values)
                if mixed or nan.any():  # None where not halted: an object array
                    array = np.full(n, None, dtype=object)
                    if not nan.all():
                        array[idx] = [None if v != v else v for v in values.tolist()]
                else:
                    array = values.copy() if whole else np.zeros(n)
                    if not whole:
                        array[idx] = values
            else:
                array = arrays[key]
            # One mask for every key where no other env's info follows (it would set its own).
            infos[key], infos[f"_{key}"] = array, mask if whole else mask.copy()
        return infos


class Solo:
    """One ``WipingEnv``'s compiled step, which its :meth:`WipingEnv.step` takes where it can
    (a pool of one env, no threads): ``step`` returns None where the Python step must run
    instead (an action it would refuse: that step raises the error)."""

    def __init__(self, env: WipingEnv):
        self.core = PoolCore([env], Workers(1, "tmskills-solo", 1))
        self.steps = 0  # steps taken compiled
        # What the last compiled step's row was set up with (its warning counts and fault
        # limits: every reset makes new ones; the reference's version), None where the next
        # step must set the row up again.
        self._steady: tuple | None = None

    def step(self, action):
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            return None
        values = a.tolist() if a.shape == (wiping.ACTION_SIZE,) else None
        if values is None or not all(math.isfinite(v) for v in values):
            self._steady = None
            return None
        core = self.core
        env = core.units[0]
        rotating = values[3] != 0.0 or values[4] != 0.0 or values[5] != 0.0
        steady = self._steady
        if (
            steady is None  # the steady step: the row as the last step left it (PoolCore.step_steady's check)
            or rotating
            or env._warning_counts is not steady[0]
            or env._fault_limits is not steady[1]
            or env.reference_version != steady[2]
            or env._guard.state != EpisodeGuard.RUNNING
            or env.ft_noise_n > 0
        ):
            if not core._begin_compiled(0, env, rotating):
                self._steady = None
                return None
            noisy = env.ft_noise_n > 0
            self._steady = None if noisy else (env._warning_counts, env._fault_limits, env.reference_version)
        core.actions[0] = a
        run_lane(mujoco_c.FUNCTIONS, C_FUNCTIONS, core.table, core._lanes[0], core.firsts)
        row = core.info[0].tolist()
        if row[I_CODE] != faults.NO_FAULT or row[I_TERMINATED] or row[I_TRUNCATED]:
            core._end_compiled(self._all)
            self._steady = None
            row = core.info[0].tolist()
        self.steps += 1
        return core.result_of(0, row)

    _all = (0,)


def check_actions(actions, space: gym.spaces.Box, n: int) -> np.ndarray:
    """The batch of actions as an (n, *shape) real array; one ``ValueError`` naming the first
    env whose action has the wrong shape or dtype."""
    shape = space.shape
    if isinstance(actions, (list, tuple)):
        if len(actions) != n:
            raise ValueError(f"actions must hold one action per env ({n}), got {len(actions)}")
        rows = []
        for i, a in enumerate(actions):
            a = np.asarray(a)
            if a.shape != shape or a.dtype.kind not in "fiu":
                raise ValueError(
                    f"env {i}'s action must be real numbers of shape {shape}, got {a.dtype} of shape {a.shape}"
                )
            rows.append(a)
        return np.stack(rows).astype(np.float64)
    a = np.asarray(actions)
    if a.dtype.kind not in "fiu" or a.shape != (n, *shape):
        i = (
            0
            if a.ndim == 0 or a.shape[:1] != (n,)
            else next((k for k in range(n) if np.asarray(a[k]).shape != shape), 0)
        )
        raise ValueError(
            f"env {i}'s action must be real numbers of shape {shape} (actions: "
            f"{(n, *shape)}, one row per env), got {a.dtype} of shape {a.shape}"
        )
    return a


class PoolVectorEnv(ThreadVectorEnv):
    """Gymnasium's ``VectorEnv`` over a :class:`PoolCore`: ``gym.make_vec(id, num_envs=n,
    vectorization_mode="vector_entry_point")`` for the three registered ids. Resets, infos,
    ``call``/``get_attr`` and the autoreset modes are :class:`ThreadVectorEnv`'s (resets in its
    lanes); a step is the pool's (module docstring)."""

    single_action_space: gym.spaces.Box  # the three ids' actions are Boxes

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], threads: int | None = None, **kwargs):
        check_counts(len(env_fns), threads)
        super().__init__(env_fns, threads=threads, **kwargs)
        self._batch_shape = (self.num_envs, *self.single_action_space.shape)
        self._clear: np.ndarray | None = None  # _autoreset_envs while it is known to be all False
        try:
            self.core = PoolCore(self.envs, self._workers)
        except BaseException:
            super().close()
            raise

    def step(self, actions):
        if self.closed:
            raise ClosedEnvironmentError("step() on a closed pool: make a new one")
        self.core.start_clock()
        if not (type(actions) is np.ndarray and actions.shape == self._batch_shape and actions.dtype.kind in "fiu"):
            actions = check_actions(actions, self.single_action_space, self.num_envs)
        mode = self.autoreset_mode
        ended = self._autoreset_envs
        restart = None  # no env restarts this step
        if ended is not self._clear and ended.any():
            if mode == AutoresetMode.DISABLED:
                raise gym.error.ResetNeeded(
                    f"env {int(np.flatnonzero(ended)[0])}'s episode has ended: reset it (reset_mask) before stepping"
                )
            if mode == AutoresetMode.NEXT_STEP:
                restart = ended.copy()
        try:
            infos = self._step(actions, restart, mode)
        except BaseException:
            self.close()  # an interrupted step (Ctrl-C): no lane left running, the pool closed
            raise
        result = (
            self._observations.copy() if self.copy else self._observations,
            self._rewards.copy(),
            self._terminations.copy(),
            self._truncations.copy(),
            infos,
        )
        self.core.stop_clock()
        return result

    def _step(self, actions, restart, mode) -> dict:
        n, core = self.num_envs, self.core
        steady = None if restart is not None else core.step_steady(actions)
        if steady is not None:
            results, compiled = steady
        else:
            stepped = np.flatnonzero(~restart).tolist() if restart is not None else range(n)
            results, compiled = core.step(actions, stepped)
        if not results and not core.faulted:
            whole = self._step_whole(compiled, mode)
            if whole is not None:
                return whole
        if restart is None:
            restart = np.zeros(n, dtype=np.bool_)
        observations = self._observations
        tasks = core.task_compiled
        for which, obs, rows, (reward_col, terminated_col, truncated_col) in (
            (compiled, core.obs, core.info, (I_REWARD, I_TERMINATED, I_TRUNCATED)),
            (tasks, core.task_obs, core.task_info, (TI_REWARD, TI_TERMINATED, TI_TRUNCATED)),
        ):
            if not which:
                continue
            idx = slice(None) if len(which) == n else np.asarray(which, dtype=np.int64)  # every env: no copy
            rows = rows[idx]
            observations[idx] = obs[idx]
            self._rewards[idx] = rows[:, reward_col]
            self._terminations[idx] = rows[:, terminated_col] > 0
            self._truncations[idx] = rows[:, truncated_col] > 0
        if mode == AutoresetMode.SAME_STEP:  # the ended envs' infos are the resets'
            ended = [i for i in compiled if self._terminations[i] or self._truncations[i]]
            for i in ended:
                results[i] = core.result_of(i)
            ended_tasks = [i for i in tasks if self._terminations[i] or self._truncations[i]]
            for i in ended_tasks:
                results[i] = core.task_result_of(i)
            if ended:
                compiled = [i for i in compiled if i not in results]
            if ended_tasks:
                tasks = [i for i in tasks if i not in results]
        infos: dict = {}
        if compiled:
            infos = core.merge_infos(infos, compiled, mixed=len(compiled) < n)
        if tasks:
            infos = core.merge_task_infos(infos, tasks)
        done, pairs = set(compiled), []
        done.update(tasks)
        for i in range(n):
            if i in done:
                continue
            if restart[i]:
                obs, info = self.envs[i].reset()
                reward, terminated, truncated = 0.0, False, False
            else:
                obs, reward, terminated, truncated, info = results[i]
                if obs is None:  # an action with NaN or inf: the episode ends where it was
                    obs = observations[i].copy()
                if mode == AutoresetMode.SAME_STEP and (terminated or truncated):
                    infos = self._add_info(infos, {"final_obs": obs, "final_info": info}, i)
                    obs, info = self.envs[i].reset()
            observations[i] = obs
            self._rewards[i], self._terminations[i], self._truncations[i] = reward, terminated, truncated
            pairs.append((i, info))
        infos = self._merge_infos(infos, pairs)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return infos

    def _step_whole(self, compiled: list, mode) -> dict | None:
        """The batched results of a step where every env's whole step was compiled and none
        faulted, the infos lazily (:class:`LazyInfos`); None where the general path must
        assemble them (a same-step autoreset of an env whose episode ended)."""
        core, n = self.core, self.num_envs
        wiping_ = len(compiled) == n
        obs: np.ndarray
        if wiping_:
            obs, rows, columns = core.obs, core.info, (I_REWARD, I_TERMINATED, I_TRUNCATED)
        elif len(core.task_compiled) == n:
            obs, rows, columns = core.task_obs, core.task_info, (TI_REWARD, TI_TERMINATED, TI_TRUNCATED)
        else:
            return None
        ended = self._autoreset_envs
        self._clear = None
        count = _gather(
            rows,
            obs,
            *columns,
            mode == AutoresetMode.SAME_STEP,
            self._observations,
            self._rewards,
            self._terminations,
            self._truncations,
            ended,
        )
        if count < 0:
            return None
        if count == 0:
            self._clear = ended  # no env ended: the next step need not look
        return core.lazy_infos() if wiping_ else core.lazy_task_infos()

    def _merge_infos(self, infos: dict, pairs: list) -> dict:
        """``_add_info(infos, info, i)`` for every ``(i, info)`` of ``pairs`` in turn, key by key
        instead of env by env (one array operation per key where the values are numbers or
        arrays): the same arrays, dtypes and masks (an array's dtype is that of the first env's
        value, as Gymnasium's)."""
        if len(pairs) < 2:
            for i, info in pairs:
                infos = self._add_info(infos, info, i)
            return infos
        n = self.num_envs
        first_keys = pairs[0][1].keys()
        if not infos and len(pairs) == n and all(info.keys() == first_keys for _, info in pairs):
            return self._merge_alike(infos, [info for _, info in pairs])
        keys: dict = {}
        for _, info in pairs:
            keys.update(dict.fromkeys(info))
        for key in keys:
            present = [(i, info[key]) for i, info in pairs if key in info]
            first = present[0][1]
            if key == "final_obs" or isinstance(first, dict):
                for i, info in pairs:
                    if key in info:
                        infos = self._add_info(infos, {key: info[key]}, i)
                continue
            idx = [i for i, _ in present]
            array = infos.get(key)
            numeric = is_numeric_info(first)
            if array is None:
                array = empty_info_array(first, n)
            if array.dtype != object and (numeric or isinstance(first, np.ndarray)):
                values = [v for _, v in present]
                array[idx] = np.stack(values) if isinstance(first, np.ndarray) else values
            else:
                for i, value in present:
                    array[i] = value
            mask = infos.get(f"_{key}")
            if mask is None:
                mask = np.zeros(n, dtype=np.bool_)
            mask[idx] = True
            infos[key], infos[f"_{key}"] = array, mask
        return infos

    def _merge_alike(self, infos: dict, dicts: list[dict]) -> dict:
        """:meth:`_merge_infos` where every env has an info with the same keys (the common
        case): one array per key straight from its column, one mask for all keys; built when
        a key is read (:class:`LazyInfos`) where no value is a dict."""
        keys = list(dicts[0])
        if not infos and "final_obs" not in keys and not any(isinstance(v, dict) for v in dicts[0].values()):
            builders: dict = {}
            for key in keys:
                builders[key], builders[f"_{key}"] = _alike_value, _alike_mask
            return LazyInfos(builders, dicts)
        mask = np.ones(len(dicts), dtype=np.bool_)
        for key in keys:
            if key == "final_obs" or isinstance(dicts[0][key], dict):
                for i, info in enumerate(dicts):
                    infos = self._add_info(infos, {key: info[key]}, i)
                continue
            infos[key], infos[f"_{key}"] = _alike_value(dicts, key), mask
        return infos


def _alike_value(dicts: list[dict], key: str) -> np.ndarray:
    """The batched array of ``key`` over envs' infos that all have it: the dtype of the first
    env's value, as Gymnasium's ``_add_info`` makes it."""
    column = [info[key] for info in dicts]
    first = column[0]
    if is_numeric_info(first):
        return np.array(column, dtype=type(first))
    if isinstance(first, np.ndarray) and all(isinstance(v, np.ndarray) and v.shape == first.shape for v in column):
        return np.stack(column).astype(first.dtype, copy=False)
    array = np.full(len(column), fill_value=None, dtype=object)
    for i, value in enumerate(column):
        array[i] = value
    return array


def _alike_mask(dicts: list[dict], key: str) -> np.ndarray:
    return np.ones(len(dicts), dtype=np.bool_)


def pool_vector_entry(env_id: str):
    """The ``vector_entry_point`` of ``env_id``: :class:`PoolVectorEnv` of ``num_envs``
    ``gym.make(env_id, ...)`` environments on ``threads`` lanes (default: one per core)."""

    def make_vector(
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        threads: int | None = None,
        backend: str = "pool",
        **kwargs,
    ) -> ThreadVectorEnv:
        num_envs, threads = check_counts(num_envs, threads)
        if backend not in ("pool", "threads"):
            raise ValueError(
                f"backend must be 'pool' (the physics of all envs in one call per "
                f"lane) or 'threads' (each env's whole step in a lane), got {backend!r}"
            )

        def make_one():
            return gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)

        cls = PoolVectorEnv if backend == "pool" else ThreadVectorEnv
        return cls([make_one] * num_envs, threads=threads, autoreset_mode=autoreset_mode)

    make_vector.__name__ = make_vector.__qualname__ = f"make_vector[{env_id}]"
    return make_vector


def pool_vec_env(env_fns: Sequence[Callable[[], gym.Env]], threads: int | None = None):
    """Stable-Baselines3's ``VecEnv`` over a :class:`PoolCore` (SB3's semantics: auto-reset in
    the step, ``terminal_observation``, ``TimeLimit.truncated``), equal to its ``DummyVecEnv``
    over the same factories."""
    check_counts(len(env_fns), threads)
    return _pool_vec_env_class()(env_fns, threads)


_SB3_CLASS: list = []


def _pool_vec_env_class() -> type:
    if _SB3_CLASS:
        return _SB3_CLASS[0]
    base: Any = thread_vec_env_class()  # SB3's class, made on first use

    class PoolVecEnv(base):
        """SB3's ``DummyVecEnv`` whose steps are the pool's (resets in :class:`Workers` lanes)."""

        def __init__(self, fns, threads: int | None = None):
            super().__init__(fns, threads)
            try:
                self.core = PoolCore(self.envs, self._workers)
            except BaseException:
                base.close(self)
                raise
            self.closed = False

        def step_async(self, actions):
            if self.closed:
                raise ClosedEnvironmentError("step() on a closed pool: make a new one")
            self.core.start_clock()
            self.actions = check_actions(actions, self.action_space, self.num_envs)

        def step_wait(self):
            try:
                steady = self.core.step_steady(self.actions)
                results, compiled = steady if steady is not None else self.core.step(self.actions, range(self.num_envs))
                for i in compiled:
                    results[i] = self.core.result_of(i)
                for i in self.core.task_compiled:
                    results[i] = self.core.task_result_of(i)
                for i in range(self.num_envs):
                    obs, reward, terminated, truncated, info = results[i]
                    if obs is None:  # an action with NaN or inf
                        obs = self._last_obs(i)
                    info["TimeLimit.truncated"] = truncated and not terminated
                    done = terminated or truncated
                    if done:
                        info["terminal_observation"] = obs
                        obs, self.reset_infos[i] = self.envs[i].reset()
                    self.buf_rews[i], self.buf_dones[i], self.buf_infos[i] = reward, done, info
                    self._save_obs(i, obs)
            except BaseException:
                self.close()
                raise
            result = (self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones), copy_infos(self.buf_infos))
            self.core.stop_clock()
            return result

        def _last_obs(self, i):
            return np.copy(self.buf_obs[None][i])  # the ids' observations are Boxes

        def close(self):
            if self.closed:
                return
            self.closed = True
            base.close(self)

    PoolVecEnv.__module__ = __name__
    _SB3_CLASS.append(PoolVecEnv)
    return PoolVecEnv


# The registered ids' vector entry points (tmskills/__init__.py names them).
wiping_v0 = pool_vector_entry("tmskills/Wiping-v0")
wipe_dirt_v1 = pool_vector_entry("tmskills/WipeDirt-v1")
tank_schedule_v1 = pool_vector_entry("tmskills/TankSchedule-v1")

__all__ = ["MAX_ENVS", "PoolCore", "PoolVectorEnv", "Solo", "default_threads", "pool_vec_env"]
