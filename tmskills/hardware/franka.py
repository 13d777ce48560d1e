"""Execute a planned skill on a Franka through franky, with the simulation's own controller.

One controller, two plants. Every 1 kHz tick franky calls :meth:`FrankaSkillRun._tick` with the
robot's state; it reads the plant -- joints, the EE pose ``O_T_EE``, the Jacobian from the
robot's model (``franky.Model.zero_jacobian``), the pressing force from a
:class:`tmskills.hardware.force.ForceSource` -- and calls
:func:`tmskills.control.ufic.control_tick`, the function the MuJoCo loop calls: the same UFIC,
tank, valve, injection and contact watch, the same gains. What differs is what the robot does
itself: gravity (the robot adds it to every commanded torque) and Coriolis (franky's
``compensate_coriolis``) are compensated outside the tank, as MuJoCo's ``qfrc_bias`` is in
simulation; franky ramps torque steps at ``max_delta_tau`` N m per tick; a torque published in
a tick's callback is applied from the next tick on.

The skill runs as the environment runs it: the tank starts with the budget's
``tank_initial_j``; before control period k (10 ticks) the budget injects ``inject_j(k, info)``
in equal parts per tick; row k of the record is what period k did, in
:mod:`tmskills.schema`'s layout. A run ends at the skill's end, :data:`BRAKE_S` after a halt
(the watch's or :meth:`FrankaSkillRun.halt`), or at once on a fault (a non-finite torque, an
exception in the callback, franky's own error, Ctrl-C); then :func:`safe_stop`.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from tmskills import schema
from tmskills.budget import Budget, ScalarBudget
from tmskills.cell import robot as panda
from tmskills.cell.geometry import mat_to_quat
from tmskills.control import Ticks, ufic, watch
from tmskills.control.ufic import UficGains
from tmskills.execute import Trace
from tmskills.limits import CONTROL_PERIOD_S, PHYSICS_TICK_S
from tmskills.skill import Skill

TICKS_PER_PERIOD = round(CONTROL_PERIOD_S / PHYSICS_TICK_S)
BRAKE_S = 0.2                  # the halted controller brakes this long before the robot stops
MAX_DELTA_TAU_NM = 1.0         # franky's default torque-rate limit, N m per tick
SIGNAL_TIMEOUT_S = 0.05        # franky stops the motion if no torque comes for this long


@dataclass
class Timing:
    """The callback's own cost (s per tick: plant read + control_tick + set_torque) and the
    ticks the robot ran without a new torque from us (libfranka's time jumped by > 1 ms)."""

    compute_s: np.ndarray
    missed_ticks: int

    @classmethod
    def merged(cls, timings) -> "Timing":
        """Several runs' timing as one (their ticks together, their missed ticks summed)."""
        return cls(np.concatenate([t.compute_s for t in timings]), sum(t.missed_ticks for t in timings))

    def summary(self) -> dict:
        c = self.compute_s * 1e3
        return {"ticks": int(len(c)), "missed_ticks": int(self.missed_ticks),
                "compute_ms_median": float(np.median(c)) if len(c) else None,
                "compute_ms_p99": float(np.percentile(c, 99)) if len(c) else None,
                "compute_ms_max": float(c.max()) if len(c) else None}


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
    try:
        robot.join_motion(timeout=2.0)
    except Exception:  # noqa: BLE001 -- "Move command preempted" is the expected answer
        pass
    try:
        if robot.has_errors:
            robot.recover_from_errors()
    except Exception as exc:  # noqa: BLE001
        problem = problem or f"error recovery failed: {exc}"
    return problem


class FrankaSkillRun:
    """One skill on one robot (see the module docstring). ``force`` reads the pressing wrench."""

    def __init__(self, robot, skill: Skill, force, budget: Budget | None = None, *,
                 gains: UficGains | None = None, max_delta_tau_nm: float = MAX_DELTA_TAU_NM,
                 q_posture=None):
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
        self._work = ufic.workspace()
        self._v, self._f_cntr, self._ctrl = np.zeros(6), np.zeros(6), np.zeros(7)
        # The plant's inputs are copied into these (franky's arrays may be read-only or strided:
        # each such variant is another compiled specialisation, compiled inside the callback).
        self._J, self._q, self._dq = np.zeros((6, 7)), np.zeros(7), np.zeros(7)
        self._pos, self._R, self._wrench = np.zeros(3), np.eye(3), np.zeros(6)
        self._bias = np.zeros(7)                   # the robot compensates: nothing added here
        self._ctrl_max = panda.TAU_MAX.copy()
        _, pos, quat, twist = skill.resample(PHYSICS_TICK_S)
        hold = TICKS_PER_PERIOD
        self._ref_pos = np.ascontiguousarray(np.concatenate([pos, np.repeat(pos[-1:], hold, 0)]))
        self._ref_quat = np.ascontiguousarray(np.concatenate([quat, np.repeat(quat[-1:], hold, 0)]))
        self._ref_twist = np.ascontiguousarray(np.concatenate([twist, np.zeros((hold, 6))]))
        self._n_rows = len(skill)
        self._last_tick = (self._n_rows - 1) * TICKS_PER_PERIOD
        n_ticks = self._last_tick + round(BRAKE_S / PHYSICS_TICK_S) + 1
        self._tick_record = np.zeros((ufic.N_TICK, n_ticks))
        self._compute = np.zeros(n_ticks)
        self._rows = {name: np.zeros(self._n_rows) for name in schema.TANK}
        self._pose = np.zeros((self._n_rows, 3)), np.zeros((self._n_rows, 4))
        self._twist_rows, self._wrench_rows = np.zeros((self._n_rows, 6)), np.zeros((self._n_rows, 6))
        self._fcntr_rows = np.zeros((self._n_rows, 6))
        self._period = {"drawn": 0.0, "fn_sum": 0.0, "n": 0, "inject": 0.0}
        self._ticks_done = 0
        self._row = 0
        self._prev_ms: int | None = None
        self._missed = 0
        self._halted_tick: int | None = None
        self._info: dict = {}
        self.fault: str | None = None
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the controller now: a first call inside the
        1 kHz callback would take seconds and trip franky's signal timeout."""
        state, ctrl = self.state.copy(), np.zeros(7)
        ufic.control_tick(self._J, self._q, self._dq, self._pos, self._R, 0.0,
                          self._ref_pos[0], self._ref_quat[0], self._ref_twist[0], self.skill.force_n,
                          np.zeros(7), self._bias, self._ctrl_max, self.params.copy(), state,
                          self._work, np.zeros(6), np.zeros(6), ctrl)
        ufic.record_tick(np.zeros((ufic.N_TICK, 1)), 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, state)

    # ------------------------------------------------------------------ set-up
    def halt(self) -> None:
        """Halt from the next tick on (valve shut, force integral frozen), then brake and stop."""
        with self._lock:
            ufic.halt(self.state)

    def _reset(self, tank_energy_j: float, q_now) -> None:
        self.budget.reset()
        self.state[ufic.S_ENERGY] = float(tank_energy_j)
        if self.q_posture is None:
            self.q_posture = np.asarray(q_now, float).copy()
        self._info = {"tank_energy": float(tank_energy_j), "energy_drawn": 0.0,
                      "energy_injected": 0.0, "power": 0.0, "valve": True, "contact": False,
                      "normal_force": 0.0, "time_s": 0.0, "halted": False, "halted_at_s": None,
                      "unstable": False, "fault": None}
        self._set_injection(1)

    def _set_injection(self, k: int) -> None:
        inject = 0.0 if k >= self._n_rows else float(self.budget.inject_j(k, self._info))
        if not np.isfinite(inject) or inject < 0:
            raise ValueError(f"the budget injected {inject} J before step {k}")
        self._period["inject"] = inject
        self.state[ufic.S_INJECT_TICK] = inject / TICKS_PER_PERIOD

    # ------------------------------------------------------------------ the 1 kHz callback
    def _tick(self, state, dt, rel_t, abs_t, signal) -> None:
        start = time.perf_counter()
        try:
            controlled = self._control(state, rel_t)
        except Exception as exc:  # noqa: BLE001 -- a fault, reported in one line, never a traceback
            self.fault = self.fault or f"controller fault: {type(exc).__name__}: {exc}"
            self._ctrl[:] = 0.0
            self._motion.set_torque(self._ctrl)
            self.done.set()
            return
        if controlled and self._ticks_done <= len(self._compute):
            self._compute[self._ticks_done - 1] = time.perf_counter() - start

    def _control(self, state, rel_t) -> bool:
        """One tick; False once the run is over (the last torque is held until the stop)."""
        if self.done.is_set():
            self._motion.set_torque(self._ctrl)
            return False
        now_ms = int(rel_t.to_msec())
        if self._prev_ms is not None and now_ms - self._prev_ms > 1:
            self._missed += now_ms - self._prev_ms - 1
        self._prev_ms = now_ms
        tick = self._ticks_done + 1                           # reference row of this tick
        q, dq, pos, R, J = self._q, self._dq, self._pos, self._R, self._J
        q[:] = state.q
        dq[:] = state.dq
        T = state.O_T_EE.matrix
        R[:] = T[:3, :3]
        pos[:] = T[:3, 3]
        J[:] = self.model.zero_jacobian(self._franky.Frame.EndEffector, state)
        wrench = self._wrench
        wrench[:] = self.force.wrench(state, R)
        f_n = float(wrench[2])
        row = min(tick, len(self._ref_pos) - 1)
        with self._lock:
            sigma, drawn, _, v_n = ufic.control_tick(
                J, q, dq, pos, R, f_n, self._ref_pos[row], self._ref_quat[row], self._ref_twist[row],
                self.skill.force_n, self.q_posture, self._bias, self._ctrl_max, self.params,
                self.state, self._work, self._v, self._f_cntr, self._ctrl)
        if not math.isfinite(float(self._ctrl.sum())):    # NaN or inf anywhere reaches the sum
            raise FloatingPointError("non-finite joint torque")
        self._motion.set_torque(self._ctrl)
        self._ticks_done = tick
        if tick <= self._tick_record.shape[1]:
            touch = math.sqrt(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2)
            ufic.record_tick(self._tick_record, tick - 1, touch, 0.0, pos[2], sigma, f_n, v_n, self.state)
        p = self._period
        p["drawn"] += drawn
        p["fn_sum"] += f_n
        p["n"] += 1
        if self.state[ufic.S_HALTED] > 0.0 and self._halted_tick is None:
            self._halted_tick = tick
        if p["n"] == TICKS_PER_PERIOD and self._row < self._n_rows - 1:
            self._end_period(sigma, f_n, T, wrench)
        if tick >= self._last_tick or (self._halted_tick is not None
                                       and tick - self._halted_tick >= BRAKE_S / PHYSICS_TICK_S):
            self.done.set()
        return True

    def _end_period(self, sigma, f_n, T, wrench) -> None:
        """Row k of the record (the period that ends now), then the injection of period k + 1."""
        self._row += 1
        k, p, rows = self._row, self._period, self._rows
        drawn = p["drawn"]
        rows["power_w"][k] = drawn / (p["n"] * PHYSICS_TICK_S)
        rows["energy_drawn_j"][k] = drawn
        rows["energy_injected_j"][k] = p["inject"]
        rows["tank_energy_j"][k] = self.state[ufic.S_ENERGY]
        rows["normal_force_n"][k] = p["fn_sum"] / p["n"]
        rows["contact"][k] = float(f_n > self.gains.contact_force_n)
        valve_open = self.state[ufic.S_ENERGY] >= self.params[ufic.P_EPS] and self.state[ufic.S_HALTED] == 0
        rows["valve"][k] = float(valve_open)
        self._pose[0][k] = T[:3, 3]
        self._pose[1][k] = mat_to_quat(T[:3, :3])
        self._twist_rows[k] = self._v
        self._wrench_rows[k] = wrench
        self._fcntr_rows[k] = sigma * self._f_cntr
        halted = bool(self.state[ufic.S_HALTED])
        self._info = {"tank_energy": float(rows["tank_energy_j"][k]), "energy_drawn": drawn,
                      "energy_injected": p["inject"], "power": float(rows["power_w"][k]),
                      "valve": bool(valve_open), "contact": bool(rows["contact"][k]),
                      "normal_force": float(rows["normal_force_n"][k]),
                      "time_s": k * CONTROL_PERIOD_S, "halted": halted,
                      "halted_at_s": None if self._halted_tick is None
                      else self._halted_tick * PHYSICS_TICK_S,
                      "unstable": False, "fault": None}
        p["drawn"], p["fn_sum"], p["n"] = 0.0, 0.0, 0
        self._set_injection(k + 1)

    # ------------------------------------------------------------------ the run
    def run(self, *, tank_energy_j: float | None = None, poll_s: float = 0.005) -> RobotRun:
        """Hand the robot to the torque loop until the run ends (module docstring); always
        :func:`safe_stop` at the end. The robot must already be at the skill's start."""
        franky = self._franky
        state = self.robot.state
        tank = self.budget.tank_initial_j if tank_energy_j is None else float(tank_energy_j)
        self._reset(tank, state.q)
        T = state.O_T_EE.matrix
        self._pose[0][0], self._pose[1][0] = T[:3, 3], mat_to_quat(T[:3, :3])
        self._rows["tank_energy_j"][0] = tank
        self._rows["valve"][0] = float(tank >= self.params[ufic.P_EPS])
        self._motion = franky.SimpleTorqueMotion(signal_timeout=SIGNAL_TIMEOUT_S, compensate_coriolis=True,
                                                 max_delta_tau=self.max_delta_tau_nm)
        self._motion.register_callback(self._tick)
        wall = time.perf_counter()
        try:
            self.robot.move(self._motion, asynchronous=True)
            while not self.done.wait(poll_s):
                if not self.robot.is_in_control and self._ticks_done > 0:
                    self.fault = self.fault or "the robot left torque control (a reflex or an error)"
                    break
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
        steps = self._row + 1
        rows = {k: (v.astype(bool) if k in schema.BOOLEAN else v) for k, v in self._rows.items()}
        halted_at = None if self._halted_tick is None else self._halted_tick * PHYSICS_TICK_S
        trace = Trace(time_s=self.skill.time_s.copy(), desired_pos=self.skill.position_m.copy(),
                      desired_twist=self.skill.twist.copy(), force_d_n=self.skill.force_n,
                      pos=self._pose[0], quat=self._pose[1], twist=self._twist_rows,
                      wrench=self._wrench_rows, f_cntr=self._fcntr_rows, tank_initial_j=tank_j,
                      contact_start_s=self.skill.contact_start_s, unstable=self.fault is not None,
                      steps=steps, wall_s=wall_s, fault=self.fault, halted_at_s=halted_at, **rows)
        n = min(self._ticks_done, self._tick_record.shape[1])
        return RobotRun(trace=trace, ticks=Ticks.from_record(self._tick_record[:, :n].copy()),
                        timing=Timing(self._compute[:n].copy(), self._missed), fault=self.fault)


REST_M_S = 0.002              # the torque loop takes over once the TCP moves slower than this,
REST_TIMEOUT_S = 2.0          # or after this long (the impedance controller brakes what is left)


def move_to_start(robot, q_start, speed_factor: float = 0.1) -> None:
    """A franky joint motion to the skill's start (``speed_factor`` of the robot's limits), then
    wait (at most :data:`REST_TIMEOUT_S`) until the arm rests: the torque loop should not inherit
    a motion's lag (franky-sim's joint PD ends a fast joint motion centimetres behind)."""
    import franky
    motion = franky.JointMotion(franky.JointState(np.asarray(q_start, float)),
                                relative_dynamics_factor=float(speed_factor))
    robot.move(motion)
    deadline = time.perf_counter() + REST_TIMEOUT_S
    def tcp_speed_m_s() -> float:
        state = robot.state
        J = robot.model.zero_jacobian(franky.Frame.EndEffector, state)
        return float(np.linalg.norm(J[:3] @ np.asarray(state.dq)))

    while tcp_speed_m_s() >= REST_M_S and time.perf_counter() < deadline:
        time.sleep(0.01)
