"""Measure what happens between control steps: the pad's force and height at every 1 kHz tick.

An environment step runs ten physics ticks in compiled code and reports their mean force,
which hides an impact: a rigid board is hit within a few milliseconds. ``TickController``
is the environment's own controller, run one tick per call, with a record of each tick.
It changes nothing the controller computes (same law, same tank, same valve).
"""

from __future__ import annotations

import numpy as np

from tmskills.control.controller import PeriodStats, UficController
from tmskills.envs.wiping import WipingEnv


class TickController(UficController):
    """``UficController`` that records, per 1 kHz tick, the touch force, pad height and board contact.

    Install with :func:`record_ticks`. Records since the last ``reset``:
    ``touch_n`` (summed contact normal force on the pad, N), ``tcp_z_m`` (pad-face height, m),
    ``on_board`` (the pad touches the geom named "board"), ``valve_open`` (valve during the tick).
    """

    def __init__(self, env: WipingEnv):
        super().__init__(env.cell, env.controller.gains)
        model = env.cell.model
        board = [i for i in range(model.ngeom) if model.geom(i).name == "board"]
        self._board_geom = board[0] if board else -1
        self._data = env.data
        self._clear()

    def _clear(self) -> None:
        self.touch_n: list[float] = []
        self.tcp_z_m: list[float] = []
        self.on_board: list[bool] = []
        self.valve_open_ticks: list[bool] = []

    def reset(self, q_posture: np.ndarray, tank_energy_j: float) -> None:
        super().reset(q_posture, tank_energy_j)
        self._clear()

    def run(self, data, ref_pos, ref_quat, ref_twist, ref_force, inject_j: float = 0.0) -> PeriodStats:
        ticks = []
        for i in range(len(ref_pos)):
            s = super().run(data, ref_pos[i:i + 1], ref_quat[i:i + 1], ref_twist[i:i + 1],
                            ref_force[i:i + 1], inject_j / len(ref_pos))  # as the compiled loop spreads it
            ticks.append(s)
            self._record(data, s)
        return _merge(ticks)

    def _record(self, data, s: PeriodStats) -> None:
        # After mj_step2 the touch sensor holds this tick's contact force.
        self.touch_n.append(float(data.sensordata[self.cell.touch_adr]))
        self.tcp_z_m.append(float(data.site_xpos[self.cell.tcp_site, 2]))
        self.valve_open_ticks.append(s.valve_closed_steps == 0)
        hit = False
        if self._board_geom >= 0 and data.ncon:
            geoms = data.contact.geom[:data.ncon]
            pad, board = self.cell.pad_geom, self._board_geom
            hit = bool(np.any(((geoms[:, 0] == pad) & (geoms[:, 1] == board))
                              | ((geoms[:, 0] == board) & (geoms[:, 1] == pad))))
        self.on_board.append(hit)


def _merge(ticks: list[PeriodStats]) -> PeriodStats:
    """One control period's statistics from its ticks, as the compiled loop would report them."""
    n = sum(t.steps for t in ticks)
    return PeriodStats(
        energy_drawn_j=sum(t.energy_drawn_j for t in ticks),
        energy_injected_j=sum(t.energy_injected_j for t in ticks),
        tank_energy_j=ticks[-1].tank_energy_j,
        mean_power_w=sum(t.mean_power_w * t.steps for t in ticks) / max(n, 1),
        mean_normal_force_n=sum(t.mean_normal_force_n * t.steps for t in ticks) / max(n, 1),
        last_normal_force_n=ticks[-1].last_normal_force_n,
        valve_closed_steps=sum(t.valve_closed_steps for t in ticks),
        saturated_steps=sum(t.saturated_steps for t in ticks),
        contact_steps=sum(t.contact_steps for t in ticks),
        in_contact=ticks[-1].in_contact,
        steps=n,
    )


def record_ticks(env: WipingEnv) -> TickController:
    """Replace ``env``'s controller by a recording one (same gains); returns it."""
    env = env.unwrapped if hasattr(env, "unwrapped") else env
    if not isinstance(env.controller, TickController):
        env.controller = TickController(env)
    return env.controller
