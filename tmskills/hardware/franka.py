"""Execute a planned skill on a Franka through franky, with the simulation's own controller.

One controller, two plants. Every 1 kHz tick franky calls :meth:`FrankaSkillRun._tick` with the
robot's state; it copies the joints, has the :class:`tmskills.hardware.force.ForceSource` read
the pressing wrench, and makes one compiled call (:func:`tmskills.hardware.tick.robot_tick`):
the EE pose and Jacobian from the joints (Franka's kinematics with the robot's ``F_T_EE``,
checked against franky's model before the run), then :func:`tmskills.control.ufic.control_tick`,
the function the MuJoCo loop calls: the same UFIC, tank, valve, injection and contact watch,
the same gains. What differs is what the robot does itself: gravity (the robot adds it to
every commanded torque) and Coriolis (franky's ``compensate_coriolis``) are compensated
outside the tank, as MuJoCo's ``qfrc_bias`` is in simulation; franky ramps torque steps at
``max_delta_tau`` N m per tick; a torque published in a tick's callback is applied from the
next tick on.

The skill runs as the environment runs it: the tank starts with the budget's
``tank_initial_j``; before control period k (10 ticks) the budget injects ``inject_j(k, info)``
in equal parts per tick; row k of the record is what period k did, in
:mod:`tmskills.schema`'s layout. A run ends at the skill's end, :data:`BRAKE_S` after a halt
(the watch's or :meth:`FrankaSkillRun.halt`), or at once on a fault (a non-finite torque, an
exception in the callback, one of the run's limits (:class:`RunLimits`: force, depth, contact),
franky's own error, Ctrl-C, SIGTERM or SIGHUP); then :func:`safe_stop`.
"""

from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field

import numpy as np

from tmskills import schema
from tmskills.budget import Budget, ScalarBudget
from tmskills.cell import robot as panda
from tmskills.cell.geometry import mat_to_quat
from tmskills.control import Ticks, ufic, watch
from tmskills.control.tank import valve
from tmskills.control.ufic import UficGains
from tmskills.execute import Trace
from tmskills.hardware import kinematics, tick
from tmskills.hardware.tick import TICKS_PER_PERIOD
from tmskills.limits import CONTROL_PERIOD_S, PHYSICS_TICK_S
from tmskills.skill import Skill

BRAKE_S = 0.2  # the halted controller brakes this long before the robot stops
MAX_DELTA_TAU_NM = 1.0  # franky's default torque-rate limit, N m per tick
SIGNAL_TIMEOUT_S = 0.05  # franky stops the motion if no torque comes for this long

# The run's limits (RunLimits' defaults): a force far beyond f_d, a pad face pressed past the
# planned surface, no contact long after the plan's: what a wrong --ee-offset, a far too low
# --max-delta-tau or a surface not where the plan has it do. Measured on franky-sim with the
# 5 N line (docs/franka.md): a right offset peaks at 7.3 N and sits 1.5-2.2 mm beyond the
# plan; --ee-offset -0.05 touched 3-6 cm short of it at 14-47 N (285 N peak).
FORCE_LIMIT_FACTOR = 3.0  # the force limit: 3 x f_d, at least f_d + 10 N, at most 100 N
FORCE_LIMIT_MARGIN_N = 10.0
FORCE_LIMIT_CAP_N = 100.0
DEPTH_LIMIT_M = 0.02  # twice the pad's 10 mm spring travel
CONTACT_WITHIN_S = 1.0  # contact must come within this long after the contact phase begins


def force_limit_n(f_d_n: float) -> float:
    """The default force limit for a skill pressing ``f_d_n``: ``min(100, max(3 f_d, f_d + 10))`` N."""
    return min(FORCE_LIMIT_CAP_N, max(FORCE_LIMIT_FACTOR * f_d_n, f_d_n + FORCE_LIMIT_MARGIN_N))


@dataclass(frozen=True)
class RunLimits:
    """What ends a run as a fault, checked in the compiled tick (:mod:`tmskills.hardware.tick`):
    the force the pad exerts above ``force_n`` (None: :func:`force_limit_n` of the skill's f_d)
    for 3 ms; the TCP more than ``depth_m`` beyond the planned surface, or in contact more than
    that short of it; no contact ``contact_within_s`` after the contact phase began. 0 (or
    None for ``contact_within_s``) turns a check off."""

    force_n: float | None = None
    depth_m: float = DEPTH_LIMIT_M
    contact_within_s: float | None = CONTACT_WITHIN_S

    def __post_init__(self):
        for name in ("force_n", "depth_m", "contact_within_s"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"RunLimits.{name} must be finite and >= 0, got {value}")


class StopSignal(KeyboardInterrupt):
    """SIGTERM or SIGHUP during a run: taken as Ctrl-C is (a safe stop, the record kept)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.name = signal.Signals(signum).name


@contextmanager
def stop_signals():
    """SIGTERM and SIGHUP raise :class:`StopSignal` in the main thread while the block runs
    (elsewhere, or where signals cannot be set, nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum, frame):
        if not fired:  # once: a second signal must not cut the safe stop short
            fired.append(signum)
            raise StopSignal(signum)

    previous = {}
    try:
        for sig in (signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, handler)
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@dataclass
class Timing:
    """The callback's own cost (s per tick: state copy, force, the compiled tick, set_torque)
    and the ticks the robot ran without a new torque from us (libfranka's time jumped > 1 ms)."""

    compute_s: np.ndarray
    missed_ticks: int

    @classmethod
    def merged(cls, timings) -> Timing:
        """Several runs' timing as one (their ticks together, their missed ticks summed)."""
        return cls(np.concatenate([t.compute_s for t in timings]), sum(t.missed_ticks for t in timings))

    def summary(self) -> dict:
        c = self.compute_s * 1e3
        return {
            "ticks": int(len(c)),
            "missed_ticks": int(self.missed_ticks),
            "compute_ms_median": float(np.median(c)) if len(c) else None,
            "compute_ms_p99": float(np.percentile(c, 99)) if len(c) else None,
            "compute_ms_max": float(c.max()) if len(c) else None,
        }


@dataclass
class RobotRun:
    """What a run on the robot did: the step trace (as :func:`tmskills.execute.execute_skill`
    returns it), every tick, the timing, and why it ended early (None: it did not)."""

    trace: Trace
    ticks: Ticks
    timing: Timing
    fault: str | None = None
    info: dict = field(default_factory=dict)


def safe_stop(robot) -> str | None:
    """Stop whatever runs and clear the robot's errors; returns a one-line problem, or None."""
    problem = None
    try:
        robot.stop()
    except Exception as exc:  # noqa: BLE001 -- a stop must not raise
        problem = f"robot.stop() failed: {exc}"
    with suppress(Exception):  # "Move command preempted" is the expected answer
        robot.join_motion(timeout=2.0)
    try:
        if robot.has_errors:
            robot.recover_from_errors()
    except Exception as exc:  # noqa: BLE001
        problem = problem or f"error recovery failed: {exc}"
    return problem


class FrankaSkillRun:
    """One skill on one robot (see the module docstring). ``force`` reads the pressing wrench."""

    def __init__(
        self,
        robot,
        skill: Skill,
        force,
        budget: Budget | None = None,
        *,
        gains: UficGains | None = None,
        max_delta_tau_nm: float = MAX_DELTA_TAU_NM,
        q_posture=None,
        pacer=None,
        limits: RunLimits | None = None,
    ):
        import franky

        self._franky = franky
        self.robot, self.skill, self.force = robot, skill, force
        self.budget = budget if budget is not None else ScalarBudget(200.0)
        self.gains = gains or UficGains()
        self.max_delta_tau_nm = float(max_delta_tau_nm)
        self.model = robot.model
        # Gravity is the robot's; the F/T reading comes load-compensated: no tool weight here.
        self.params = self.gains.pack(0.0, (0.0, 0.0, 0.0), PHYSICS_TICK_S)
        if self.budget.contact_watch is None:
            watch.disable(self.params)
        else:
            self.budget.contact_watch.pack(self.params)
        self.state = np.zeros(ufic.N_STATE)
        self.state[ufic.S_TCONTACT] = -1.0
        self.state[ufic.S_HALT_COUNTDOWN] = -1.0
        self.q_posture = None if q_posture is None else np.asarray(q_posture, float)
        # A simulator that waits for each tick's torque (tmskills.hardware.sim's lockstep):
        # begin() before the torque loop starts, answered(state) after each published torque.
        self.pacer = pacer
        self._work, self._kin = ufic.workspace(), kinematics.workspace()
        self._plant = tick.plant_arrays()
        self._ctrl = np.zeros(7)
        # franky's state is copied into these (its arrays are read-only: another compiled
        # specialisation, compiled inside the callback); the force source writes into _raw.
        self._q, self._dq, self._raw = np.zeros(7), np.zeros(7), np.zeros(6)
        self._F_T_EE = np.eye(4)
        self._bias = np.zeros(7)  # the robot compensates: nothing added here
        self._ctrl_max = panda.TAU_MAX.copy()
        self._f_d = float(skill.force_n)
        _, pos, quat, twist = skill.resample(PHYSICS_TICK_S)
        hold = TICKS_PER_PERIOD
        self._ref_pos = np.ascontiguousarray(np.concatenate([pos, np.repeat(pos[-1:], hold, 0)]))
        self._ref_quat = np.ascontiguousarray(np.concatenate([quat, np.repeat(quat[-1:], hold, 0)]))
        self._ref_twist = np.ascontiguousarray(np.concatenate([twist, np.zeros((hold, 6))]))
        self._n_rows = len(skill)
        last_tick = (self._n_rows - 1) * TICKS_PER_PERIOD
        brake_ticks = round(BRAKE_S / PHYSICS_TICK_S)
        n_ticks = last_tick + brake_ticks + 1
        self._tick_record = np.zeros((ufic.N_TICK, n_ticks))
        self._compute = np.zeros(n_ticks)
        self._rows = np.zeros((self._n_rows, tick.N_ROW))
        self.limits = limits if limits is not None else RunLimits()
        lim = self.limits
        self.force_limit_n = force_limit_n(self._f_d) if lim.force_n is None else float(lim.force_n)
        contact_tick = int(round(skill.contact_start_s / PHYSICS_TICK_S))
        contact_by = 0 if not lim.contact_within_s else contact_tick + round(lim.contact_within_s / PHYSICS_TICK_S)
        self._c = tick.counters(
            last_tick,
            brake_ticks,
            getattr(force, "in_base_frame", False),
            force_max_n=self.force_limit_n,
            depth_max_m=lim.depth_m,
            contact_tick=contact_tick,
            contact_by_tick=contact_by,
        )
        self._info: dict = {}
        self.fault: str | None = None
        self.done = threading.Event()
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the tick now: a first call inside the 1 kHz
        callback would take seconds and trip franky's signal timeout."""
        c = self._c.copy()
        c[tick.C_LAST_TICK] = 1e9
        tick.robot_tick(
            0,
            self._q,
            self._dq,
            self._raw,
            self._F_T_EE,
            self._ref_pos,
            self._ref_quat,
            self._ref_twist,
            self._f_d,
            np.zeros(7),
            self._bias,
            self._ctrl_max,
            self.params.copy(),
            self.state.copy(),
            self._work,
            self._kin,
            tick.plant_arrays(),
            np.zeros(7),
            np.zeros((ufic.N_TICK, 1)),
            np.zeros((2, tick.N_ROW)),
            c,
        )

    # ------------------------------------------------------------------ set-up
    def halt(self) -> None:
        """Halt from the next tick on (valve shut, force integral frozen), then brake and stop.
        (The tick and this hold the GIL throughout: they never interleave.)"""
        ufic.halt(self.state)

    def _reset(self, tank_energy_j: float, q_now) -> None:
        self.budget.reset()
        self.state[ufic.S_ENERGY] = float(tank_energy_j)
        # The tank's ceiling (tmskills.control.tank): never below what it starts with.
        self.params[ufic.P_EMAX] = max(self.gains.tank_max_j, float(tank_energy_j))
        if self.q_posture is None:
            self.q_posture = np.asarray(q_now, float).copy()
        self._info = {
            "tank_energy": float(tank_energy_j),
            "energy_drawn": 0.0,
            "energy_injected": 0.0,
            "power": 0.0,
            "valve": True,
            "contact": False,
            "normal_force": 0.0,
            "time_s": 0.0,
            "halted": False,
            "halted_at_s": None,
            "unstable": False,
            "fault": None,
        }
        self._set_injection(1)

    def _set_injection(self, k: int) -> None:
        inject = 0.0 if k >= self._n_rows else float(self.budget.inject_j(k, self._info))
        if not np.isfinite(inject) or inject < 0:
            raise ValueError(f"the budget injected {inject} J before step {k}")
        self._c[tick.C_INJECT] = inject
        self.state[ufic.S_INJECT_TICK] = inject / TICKS_PER_PERIOD

    # ------------------------------------------------------------------ the 1 kHz callback
    def _tick(self, state, dt, rel_t, abs_t, signal) -> None:
        """franky's callback: the state into arrays, the force, one compiled call, the torque.
        Local names only: each attribute or dict lookup here is paid 1,000 times a second."""
        start = time.perf_counter()
        ctrl, pacer = self._ctrl, self.pacer
        if self.done.is_set():
            self._motion.set_torque(ctrl)  # held until the stop
            if pacer is not None:
                pacer.answered(state)
            return
        c = self._c
        try:
            self._q[:] = state.q
            self._dq[:] = state.dq
            self.force.read(state, self._raw)
            bits = tick.robot_tick(
                rel_t.to_msec(),
                self._q,
                self._dq,
                self._raw,
                self._F_T_EE,
                self._ref_pos,
                self._ref_quat,
                self._ref_twist,
                self._f_d,
                self.q_posture,
                self._bias,
                self._ctrl_max,
                self.params,
                self.state,
                self._work,
                self._kin,
                self._plant,
                ctrl,
                self._tick_record,
                self._rows,
                c,
            )
            if bits & tick.NON_FINITE:
                raise FloatingPointError("non-finite joint torque")
            if bits & tick.FAULT:
                self.fault = self.fault or self._limit_fault()
            self._motion.set_torque(ctrl)
            if bits & tick.PERIOD_END:
                self._end_period()
            if bits & tick.DONE:
                self.done.set()
        except Exception as exc:  # noqa: BLE001 -- a fault, reported in one line, never a traceback
            self.fault = self.fault or f"controller fault: {type(exc).__name__}: {exc}"
            ctrl[:] = 0.0
            self._motion.set_torque(ctrl)
            self.done.set()
            if pacer is not None:
                pacer.answered(state)
            return
        n = int(c[tick.C_TICK])
        if n <= len(self._compute):
            self._compute[n - 1] = time.perf_counter() - start
        if pacer is not None:
            pacer.answered(state)

    def _limit_fault(self) -> str:
        """The one line of a limit's fault (:mod:`tmskills.hardware.tick`), once, after the run's
        last tick: it builds a string."""
        c = self._c
        code, value, t = int(c[tick.C_FAULT]), float(c[tick.C_FAULT_VALUE]), c[tick.C_FAULT_TICK] * PHYSICS_TICK_S
        offset = "check the EE frame (--ee-offset: the pad face's distance below it)"
        if code == tick.F_FORCE:
            when = (
                "as the torque loop began (the move to the start pressed it into the surface)"
                if c[tick.C_FAULT_TICK] <= tick.FORCE_TICKS
                else f"at t = {t:.2f} s"
            )
            return (
                f"force limit: the pad pushed {value:.1f} N {when}, above the limit of "
                f"{self.force_limit_n:g} N for f_d = {self._f_d:g} N; {offset} and f_d"
            )
        if code == tick.F_DEEP:
            return (
                f"depth limit: the pad face went {100 * value:.1f} cm beyond the planned surface at "
                f"t = {t:.2f} s (limit {100 * self.limits.depth_m:g} cm): the surface is not where "
                f"the plan has it (an edge, a hole) or the EE frame is wrong (--ee-offset)"
            )
        if code == tick.F_SHORT:
            return (
                f"depth limit: the pad touched {100 * -value:.1f} cm short of the planned surface at "
                f"t = {t:.2f} s (limit {100 * self.limits.depth_m:g} cm); {offset}"
            )
        if self.state[ufic.S_ENERGY] < self.params[ufic.P_EPS]:
            return (
                f"no contact {self.limits.contact_within_s:g} s after the plan's contact at "
                f"{self.skill.contact_start_s:.2f} s (t = {t:.2f} s): the tank ran dry before the "
                f"pad reached the surface; give it more (--tank-energy)"
            )
        return (
            f"no contact {self.limits.contact_within_s:g} s after the plan's contact at "
            f"{self.skill.contact_start_s:.2f} s (t = {t:.2f} s); {offset}, the surface's "
            f"position and --max-delta-tau"
        )

    def _end_period(self) -> None:
        """The budget's injection for the next period, from what the one that ended did."""
        k = int(self._c[tick.C_ROW])
        row = self._rows[k]
        halted_tick = self._c[tick.C_HALTED_TICK]
        info: dict[str, object] = {key: float(row[tick.R_TANK + i]) for i, key in enumerate(schema.STEP_INFO.values())}
        info["valve"], info["contact"] = bool(info["valve"]), bool(info["contact"])
        info.update(
            time_s=k * CONTROL_PERIOD_S,
            halted=bool(self.state[ufic.S_HALTED]),
            halted_at_s=None if halted_tick < 0 else halted_tick * PHYSICS_TICK_S,
            unstable=False,
            fault=None,
        )
        self._info = info
        self._set_injection(k + 1)

    # ------------------------------------------------------------------ the run
    def run(self, *, tank_energy_j: float | None = None, poll_s: float = 0.005) -> RobotRun:
        """Hand the robot to the torque loop until the run ends (module docstring); always
        :func:`safe_stop` at the end. The robot must already be at the skill's start."""
        franky = self._franky
        state = self.robot.state
        self._F_T_EE[:] = kinematics.check_against_model(self.model, state)
        tank = self.budget.tank_initial_j if tank_energy_j is None else float(tank_energy_j)
        self._reset(tank, state.q)
        pos, R, _ = kinematics.ee_pose(state.q, self._F_T_EE)
        row = self._rows[0]
        row[tick.R_POS : tick.R_POS + 3], row[tick.R_ROT : tick.R_ROT + 9] = pos, R.ravel()
        row[tick.R_TANK + schema.TANK.index("tank_energy_j")] = tank
        row[tick.R_TANK + schema.TANK.index("valve")] = valve(tank, self.params[ufic.P_EPS])
        self._motion = franky.SimpleTorqueMotion(
            signal_timeout=SIGNAL_TIMEOUT_S, compensate_coriolis=True, max_delta_tau=self.max_delta_tau_nm
        )
        self._motion.register_callback(self._tick)
        if self.pacer is not None:
            self.pacer.begin()
        wall = time.perf_counter()
        try:
            self.robot.move(self._motion, asynchronous=True)
            while not self.done.wait(poll_s):
                if not self.robot.is_in_control and self._c[tick.C_TICK] > 0:
                    self.fault = self.fault or "the robot left torque control (a reflex or an error)"
                    break
        except StopSignal as exc:
            self.fault = self.fault or f"interrupted ({exc.name})"
        except KeyboardInterrupt:
            self.fault = self.fault or "interrupted (Ctrl-C)"
        except Exception as exc:  # noqa: BLE001 -- franky's errors end in a safe stop
            self.fault = self.fault or f"franky: {exc}"
        finally:
            problem = safe_stop(self.robot)
        if problem:
            self.fault = f"{self.fault}; {problem}" if self.fault else problem
        return self._result(tank, time.perf_counter() - wall)

    def _result(self, tank_j: float, wall_s: float) -> RobotRun:
        c, table = self._c, self._rows
        steps = int(c[tick.C_ROW]) + 1
        rows = {name: table[:, tick.R_TANK + i].copy() for i, name in enumerate(schema.TANK)}
        rows = {k: (v.astype(bool) if k in schema.BOOLEAN else v) for k, v in rows.items()}
        quat = np.zeros((self._n_rows, 4))
        for k in range(steps):
            quat[k] = mat_to_quat(table[k, tick.R_ROT : tick.R_ROT + 9].reshape(3, 3))
        halted_at = None if c[tick.C_HALTED_TICK] < 0 else c[tick.C_HALTED_TICK] * PHYSICS_TICK_S
        trace = Trace(
            time_s=self.skill.time_s.copy(),
            desired_pos=self.skill.position_m.copy(),
            desired_twist=self.skill.twist.copy(),
            force_d_n=self.skill.force_n,
            pos=table[:, tick.R_POS : tick.R_POS + 3].copy(),
            quat=quat,
            twist=table[:, tick.R_TWIST : tick.R_TWIST + 6].copy(),
            wrench=table[:, tick.R_WRENCH : tick.R_WRENCH + 6].copy(),
            f_cntr=table[:, tick.R_FCNTR : tick.R_FCNTR + 6].copy(),
            tank_initial_j=tank_j,
            contact_start_s=self.skill.contact_start_s,
            unstable=self.fault is not None,
            steps=steps,
            wall_s=wall_s,
            fault=self.fault,
            halted_at_s=halted_at,
            energy_refused_j=float(self.state[ufic.S_REFUSED]),
            tank_max_j=float(self.params[ufic.P_EMAX]),
            **rows,
        )
        n = min(int(c[tick.C_TICK]), self._tick_record.shape[1])
        info = {
            "peak_force_n": float(c[tick.C_PEAK_N]),
            "force_limit_n": self.force_limit_n,
            "limit_fault": int(c[tick.C_FAULT]) or None,
        }
        return RobotRun(
            trace=trace,
            ticks=Ticks.from_record(self._tick_record[:, :n].copy()),
            timing=Timing(self._compute[:n].copy(), int(c[tick.C_MISSED])),
            fault=self.fault,
            info=info,
        )


REST_M_S = 0.002  # the torque loop takes over once the TCP moves slower than this,
REST_TIMEOUT_S = 2.0  # or after this long (the impedance controller brakes what is left)


def move_to_start(robot, q_start, speed_factor: float = 0.1) -> None:
    """A franky joint motion to the skill's start (``speed_factor`` of the robot's limits), then
    wait (at most :data:`REST_TIMEOUT_S`) until the arm rests: the torque loop should not inherit
    a motion's lag (franky-sim's joint PD ends a fast joint motion centimetres behind)."""
    import franky

    motion = franky.JointMotion(
        franky.JointState(np.asarray(q_start, float)), relative_dynamics_factor=float(speed_factor)
    )
    robot.move(motion)
    deadline = time.perf_counter() + REST_TIMEOUT_S

    def tcp_speed_m_s() -> float:
        state = robot.state
        J = robot.model.zero_jacobian(franky.Frame.EndEffector, state)
        return float(np.linalg.norm(J[:3] @ np.asarray(state.dq)))

    while tcp_speed_m_s() >= REST_M_S and time.perf_counter() < deadline:
        time.sleep(0.01)
