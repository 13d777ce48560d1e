"""Several control periods in one compiled call, stopping at the first fault.

A step of ``WipeDirt-v1`` is 10 control periods. Run one at a time, each period went back to
Python for its statistics and fault checks, ~30 us with the GIL held per period, a tenth of the
step in which another environment's thread could not run. Here the periods, their
statistics (``ufic``'s accumulators, one row per period) and the fault checks of
:mod:`tmskills.envs.faults` run in one ``nogil`` call: the same arithmetic in the same order as
:meth:`tmskills.envs.WipingEnv.advance` period by period, so the same bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tmskills import mujoco_c
from tmskills.cell import linalg
from tmskills.control import tank, ufic
from tmskills.envs import faults

# One row per period: ufic's accumulators (its O_* layout), then what the period ended with.
R_FAULT = ufic.N_OUT  # the fault code (tmskills.envs.faults)
R_TCP = ufic.N_OUT + 1  # 3: the pad face's position (world)
R_TANK = ufic.N_OUT + 4  # tank energy (J)
R_HALTED = ufic.N_OUT + 5  # 1.0 when halted
N_ROW = ufic.N_OUT + 6


# Globals, not closure variables: numba keys a cached function on its closure's contents, and a
# dispatcher's (its uuid) differs in every process, so the cache was never hit (every process
# compiled run_periods afresh, seconds on its first call).
_run_substeps, _fault_code = ufic.run_substeps, faults.fault_code


def _compile(inlined_sources: str):
    """Cached like ``ufic.run_substeps`` (see there), keyed by the files whose code it runs."""

    @njit(cache=True, nogil=True)
    def run_periods(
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
        ft_noise,
        warnings,
        watched,
        warning_base,
        limits,
        bound,
        offset_m,
        first,
        rows,
    ):
        """Run periods ``first``, ``first + 1``, ... of ``rows.shape[0]``, filling their rows;
        returns the index after the last period run (it stops after a period with a fault).

        The references and the noise come one period per leading index (``ref_pos`` is
        ``(periods, ticks, 3)``, ``ft_noise`` ``(periods, ticks or 0)``): a period is then a
        contiguous array, as ``run_substeps`` gets it from Python, and runs as fast.
        """
        no_ticks = np.zeros((ufic.N_TICK, 0))
        for c in range(first, rows.shape[0]):
            out[:] = 0.0
            _run_substeps(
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
                ref_pos[c],
                ref_quat[c],
                ref_twist[c],
                ref_force[c],
                q_posture,
                params,
                state,
                out,
                last_wrench,
                board_adr,
                no_ticks,
                ft_noise[c],
            )
            for i in range(ufic.N_OUT):
                rows[c, i] = out[i]
            code = _fault_code(
                qvel,
                warnings,
                watched,
                warning_base,
                out[ufic.O_WRENCH : ufic.O_WRENCH + 6],
                site_xpos[tcp_site],
                limits,
                bound,
                offset_m,
            )
            rows[c, R_FAULT] = code
            for i in range(3):
                rows[c, R_TCP + i] = site_xpos[tcp_site, i]
            rows[c, R_TANK] = state[ufic.S_ENERGY]
            rows[c, R_HALTED] = state[ufic.S_HALTED]
            if code != faults.NO_FAULT:
                return c + 1
        inlined_sources  # noqa: B018 -- referenced, so that it is part of the cache key
        return rows.shape[0]

    return run_periods


run_periods = _compile(ufic.source_digest(ufic, tank, mujoco_c, linalg, faults))


class PeriodsJob:
    """Control periods of one simulator (a :class:`tmskills.envs.WipingEnv`) set up to run in
    one compiled call: the reference, F/T noise and result rows in buffers kept from step to
    step (the pool, :mod:`tmskills.envs.pool`, points compiled code at them once), and the
    call's arguments around them. :func:`job_for` keeps one per simulator, period count and
    noise."""

    # Set by the pool when it points compiled code at the job (tmskills.envs.pool.row_for).
    watched_flat: np.ndarray
    bound: np.ndarray
    pool_row: np.ndarray | None

    def __init__(self, sim, n_periods: int, noisy: bool, watched: np.ndarray):
        ticks = sim.substeps
        self.sim, self.n_periods, self.watched = sim, int(n_periods), watched
        self.ref_pos = np.zeros((n_periods, ticks, 3))
        self.ref_quat = np.zeros((n_periods, ticks, 4))
        self.ref_twist = np.zeros((n_periods, ticks, 6))
        self.ref_force = np.zeros((n_periods, ticks))
        self.noise = np.zeros((n_periods, ticks if noisy else 0))
        self.rows = np.zeros((n_periods, N_ROW))
        self.warning_base = np.zeros(len(watched), dtype=np.int32)
        self.limits = np.zeros(faults.N_LIMITS)
        self.inject_j = 0.0
        self.arm, self.own = sim.controller.loop_args(sim.data)
        self.pool_row = None  # the pool's table row for this job (tmskills.envs.pool)
        self.warning_source = self.limits_source = None  # what warning_base, limits were copied from

    def load(self, ref_pos, ref_quat, ref_twist, ref_force, warning_base, limits) -> None:
        """This call's reference (``n_periods * ticks`` rows, as advance_periods takes it), the
        episode's warning counts and the surface's fault limits."""
        self.ref_pos[:] = np.reshape(ref_pos, self.ref_pos.shape)
        self.ref_quat[:] = np.reshape(ref_quat, self.ref_quat.shape)
        self.ref_twist[:] = np.reshape(ref_twist, self.ref_twist.shape)
        self.ref_force[:] = np.reshape(ref_force, self.ref_force.shape)
        self.warning_base[:] = warning_base
        self.limits[:] = limits

    def run(self, first: int = 0) -> int:
        """Run periods ``first, ...`` here, in this thread; the index after the last one run."""
        sim = self.sim
        return run_periods(
            *self.arm,
            self.ref_pos,
            self.ref_quat,
            self.ref_twist,
            self.ref_force,
            *self.own,
            self.noise,
            sim.data.warning.number,
            self.watched,
            self.warning_base,
            self.limits,
            sim._height_bound,
            0.0,
            first,
            self.rows,
        )


def job_for(sim, n_periods: int, noisy: bool, watched: np.ndarray) -> PeriodsJob:
    """The simulator's :class:`PeriodsJob` for ``n_periods`` periods, with or without noise."""
    jobs = sim.__dict__.setdefault("_period_jobs", {})
    key = (int(n_periods), bool(noisy))
    if key not in jobs:
        jobs[key] = PeriodsJob(sim, n_periods, noisy, watched)
    return jobs[key]
