"""The Python face of the compiled UFIC + tank loop: buffers, reset, one control period."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import mujoco
import numpy as np

from tmskills import mujoco_c
from tmskills.cell import linalg, tool
from tmskills.cell.scene import Cell
from tmskills.control import ufic, watch
from tmskills.control.ufic import UficGains
from tmskills.control.watch import ContactWatch


@dataclass(slots=True)
class PeriodStats:
    """What one control period (several 1 kHz steps) did. Energies in J, forces in N."""

    energy_drawn_j: float
    energy_injected_j: float
    tank_energy_j: float
    mean_power_w: float
    mean_normal_force_n: float
    last_normal_force_n: float
    valve_closed_steps: int
    saturated_steps: int
    contact_steps: int
    in_contact: bool
    steps: int
    halted: bool = False  # the controller is halted (valve forced shut) at the period's end
    board_steps: int = 0  # ticks in which the pad touched the board under the surface

    @classmethod
    def idle(cls, tank_energy_j: float) -> PeriodStats:
        """A period in which nothing ran (an episode's start): zeros and the tank as it is."""
        return cls(0.0, 0.0, float(tank_energy_j), 0.0, 0.0, 0.0, 0, 0, 0, False, 0)


@dataclass(frozen=True)
class Ticks:
    """One value per 1 kHz tick: what a period's means hide (a rigid impact lasts milliseconds)."""

    touch_n: np.ndarray  # the pad's touch sensor: summed contact normal force (N)
    tcp_z_m: np.ndarray  # pad-face (TCP) height (m)
    on_board: np.ndarray  # bool: the pad touches the geom named "board"
    valve_open: np.ndarray  # bool: the valve during the tick
    force_n: np.ndarray  # normal force the controller read (F/T along the tool axis, + noise), N
    speed_n_m_s: np.ndarray  # TCP speed along the tool axis, > 0 into the surface (m/s)
    halted: np.ndarray  # bool: the controller was halted at the end of the tick
    # The contact watch's own view at the end of the tick (its filters stop once halted):
    watch_force_n: np.ndarray  # low-pass filtered force_n (N)
    watch_speed_m_s: np.ndarray  # low-pass filtered speed_n_m_s (m/s)
    watch_armed: np.ndarray  # bool: the watch is armed (contact established)

    @classmethod
    def from_record(cls, record: np.ndarray) -> Ticks:
        return cls(
            touch_n=record[ufic.T_TOUCH],
            tcp_z_m=record[ufic.T_TCP_Z],
            on_board=record[ufic.T_ON_BOARD] > 0.0,
            valve_open=record[ufic.T_VALVE] > 0.0,
            force_n=record[ufic.T_FORCE],
            speed_n_m_s=record[ufic.T_SPEED_N],
            halted=record[ufic.T_HALTED] > 0.0,
            watch_force_n=record[ufic.T_WATCH_F],
            watch_speed_m_s=record[ufic.T_WATCH_V],
            watch_armed=record[ufic.T_WATCH_ARMED] > 0.0,
        )

    @classmethod
    def concatenate(cls, parts: list[Ticks]) -> Ticks:
        if not parts:
            return cls.from_record(np.zeros((ufic.N_TICK, 0)))
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))

    def __len__(self) -> int:
        return len(self.touch_n)


def period_stats(out: list[float], inject_j: float, tank_energy_j: float, halted: bool, dt_s: float) -> PeriodStats:
    """A period's :class:`PeriodStats` from the loop's accumulators ``out`` (``ufic.O_*``, as
    Python floats: one conversion, not one per field) and the state it ended in."""
    n = int(out[ufic.O_N])
    drawn = out[ufic.O_DRAWN]
    return PeriodStats(
        energy_drawn_j=drawn,
        energy_injected_j=inject_j,
        tank_energy_j=tank_energy_j,
        mean_power_w=drawn / max(n * dt_s, 1e-12),
        mean_normal_force_n=out[ufic.O_FN_SUM] / max(n, 1),
        last_normal_force_n=out[ufic.O_FN_LAST],
        valve_closed_steps=int(out[ufic.O_CLOSED]),
        saturated_steps=int(out[ufic.O_SAT]),
        contact_steps=int(out[ufic.O_CONTACT_STEPS]),
        in_contact=bool(out[ufic.O_CONTACT_LAST]),
        steps=n,
        halted=bool(halted),
        board_steps=int(out[ufic.O_BOARD_STEPS]),
    )


class UficController:
    """Runs UFIC + tank on a cell's ``MjData`` for a slice of the desired trajectory.

    With ``record_ticks`` each :meth:`run` also leaves its per-tick :class:`Ticks` in
    ``last_ticks``, recorded inside the compiled loop (the control law is the same).

    **Halt** (:meth:`halt`, or the contact watch set by :meth:`set_watch`): from the next tick
    on the valve is forced shut and the force integral is reset and frozen, until
    :meth:`reset` or :meth:`resume`. ``ft_noise`` in :meth:`run` adds noise to the normal force it reads.
    """

    def __init__(self, cell: Cell, gains: UficGains | None = None, record_ticks: bool = False):
        self.cell = cell
        self.gains = gains or UficGains()
        self.record_ticks = bool(record_ticks)
        self.last_ticks: Ticks | None = None
        self._no_ticks = np.zeros((ufic.N_TICK, 0))
        self._no_noise = np.zeros(0)
        model = cell.model
        if list(cell.arm_dofs) != list(range(7)) or list(cell.arm_qpos) != list(range(7)):
            raise RuntimeError("the compiled loop expects the arm's joints first in the model")
        tool_mass = float(model.body_subtreemass[model.body("tool").id])
        self.params = self.gains.pack(
            tool_mass * float(linalg.norm(model.opt.gravity)), tool.tool_com_m(), float(model.opt.timestep)
        )
        self.state = np.zeros(ufic.N_STATE)
        self.out = np.zeros(ufic.N_OUT)
        self.jac = np.zeros((6, model.nv))
        self.last_wrench = np.zeros(6)
        self.ctrl_max = model.actuator_ctrlrange[:7, 1].copy()
        self.q_posture = np.zeros(7)
        self.dt_s = float(self.params[ufic.P_DT])  # the physics' tick

    def reset(self, q_posture: np.ndarray, tank_energy_j: float) -> None:
        self.state[:] = 0.0
        self.out[:] = 0.0  # no twist or wrench measured yet: nothing leaks from a previous episode
        self.state[ufic.S_TCONTACT] = -1.0
        self.state[ufic.S_HALT_COUNTDOWN] = -1.0
        self.state[ufic.S_ENERGY] = float(tank_energy_j)
        # The ceiling (tmskills.control.tank): never below what the tank was filled with.
        self.params[ufic.P_EMAX] = max(self.gains.tank_max_j, float(tank_energy_j))
        self.q_posture[:] = q_posture
        self.last_wrench[:] = 0.0
        self.last_ticks = None

    @property
    def tank_energy_j(self) -> float:
        return float(self.state[ufic.S_ENERGY])

    @property
    def energy_refused_j(self) -> float:
        """Energy the tank's ceiling did not store since the reset (J; tmskills.control.tank)."""
        return float(self.state[ufic.S_REFUSED])

    @property
    def tank_max_j(self) -> float:
        """The tank's ceiling in this episode (J): the gains' ``tank_max_j`` or the start, if higher."""
        return float(self.params[ufic.P_EMAX])

    @property
    def wrench(self) -> np.ndarray:
        """Last load-compensated F/T wrench the tool exerts (tool frame, N and N m)."""
        return self.out[ufic.O_WRENCH : ufic.O_WRENCH + 6]

    @property
    def twist(self) -> np.ndarray:
        """Last TCP twist (world frame; m/s then rad/s)."""
        return self.out[ufic.O_TWIST : ufic.O_TWIST + 6]

    @property
    def valve_open(self) -> bool:
        return self.state[ufic.S_ENERGY] >= self.params[ufic.P_EPS] and not self.halted

    @property
    def halted(self) -> bool:
        return bool(self.state[ufic.S_HALTED])

    def halt(self) -> None:
        """Halt from the next tick on: valve shut, force integral reset and frozen, until reset."""
        ufic.halt(self.state)

    def resume(self) -> None:
        """Lift a halt and begin a new contact phase, keeping the tank and the arm's state.

        The force loop goes back to its guarded approach (no contact yet, integral 0) and the
        watch to unarmed, as after :meth:`reset`; nothing else changes. A run of several skills
        (:mod:`tmskills.area`) calls it before each skill and after a recovery.
        """
        self.state[ufic.S_FINT] = 0.0
        self.state[ufic.S_TCONTACT] = -1.0
        self.state[ufic.S_HALTED] = 0.0
        self.state[ufic.S_WATCH_ARMED] = 0.0
        self.state[ufic.S_WATCH_COUNT] = 0.0
        self.state[ufic.S_HALT_COUNTDOWN] = -1.0

    def set_tool_axis_stiffness(self, stiffness_n_m: float) -> None:
        """Stiffness along the tool axis (N/m): 0 (the gains' default) while pressing, where
        that axis is force-controlled; > 0 off the surface, where the pose must be held."""
        if not np.isfinite(stiffness_n_m) or stiffness_n_m < 0:
            raise ValueError(f"stiffness must be finite and >= 0, got {stiffness_n_m}")
        self.params[ufic.P_K + 2] = float(stiffness_n_m)

    def set_watch(self, contact_watch: ContactWatch | None) -> None:
        """Run ``contact_watch`` at every tick from now on (None: no watch)."""
        if contact_watch is None:
            watch.disable(self.params)
        else:
            contact_watch.pack(self.params)

    def loop_args(self, data: mujoco.MjData) -> tuple[tuple, tuple]:
        """``ufic.run_substeps``'s arguments around the reference, which every driver of the
        compiled loop passes (:meth:`run`, :mod:`tmskills.envs.periods`): the C functions, the
        model, ``data``'s arrays and the cell's addresses before it; this controller's buffers
        and the board sensor's address after it."""
        m, c = self.cell.model, self.cell
        arm = (
            mujoco_c.FUNCTIONS,
            m._address,
            data._address,
            data.qpos,
            data.qvel,
            data.site_xpos,
            data.site_xmat,
            data.sensordata,
            data.qfrc_bias,
            data.ctrl,
            self.ctrl_max,
            self.jac,
            c.tcp_site,
            c.ft_force_adr,
            c.touch_adr,
        )
        own = (self.q_posture, self.params, self.state, self.out, self.last_wrench, c.board_contact_adr)
        return arm, own

    def run(
        self,
        data: mujoco.MjData,
        ref_pos,
        ref_quat,
        ref_twist,
        ref_force,
        inject_j: float = 0.0,
        ft_noise: np.ndarray | None = None,
    ) -> PeriodStats:
        """Run one 1 kHz step per reference row, injecting ``inject_j`` over them in equal parts.

        ``ft_noise``: N per tick added to the normal force the controller and the watch read.
        """
        if not (inject_j >= 0 and math.isfinite(inject_j)):
            raise ValueError(f"injected energy must be finite and >= 0, got {inject_j}")
        n_ref = len(ref_pos)
        if ft_noise is None:
            ft_noise = self._no_noise
        elif len(ft_noise) != n_ref:
            raise ValueError(f"ft_noise needs one value per tick ({n_ref}), got {len(ft_noise)}")
        else:
            ft_noise = np.ascontiguousarray(ft_noise, dtype=float)
        self.state[ufic.S_INJECT_TICK] = inject_j / n_ref
        self.out[:] = 0.0
        ticks = np.zeros((ufic.N_TICK, n_ref)) if self.record_ticks else self._no_ticks
        arm, own = self.loop_args(data)
        ufic.run_substeps(*arm, ref_pos, ref_quat, ref_twist, ref_force, *own, ticks, ft_noise)
        if self.record_ticks:
            self.last_ticks = Ticks.from_record(ticks)
        return period_stats(self.out.tolist(), float(inject_j), self.tank_energy_j, self.halted, self.dt_s)
