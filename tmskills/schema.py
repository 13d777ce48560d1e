"""The step record: what one control step of an executed skill is, named once for every layer.

A skill runs one control period (10 ms) at a time. Row ``k`` of every record -- the
environment's ``info``, a :class:`tmskills.execute.Trace`, a dataset row -- holds the
desired motion at ``t_k`` and what the robot did during the period that *ends* at ``t_k``
(row 0 is the start: nothing done yet, 0 W). So the power in row ``k`` is the label for
the skill's inputs in row ``k``.

**The label** ``power_w``: the mean power the energy tank paid during that period, i.e. the
energy drawn divided by the period, where the tank pays
``xdot^T f_cntr + qdot^T tau_null`` at every 1 kHz tick (the controller's Cartesian wrench
and its null-space posture torque, :func:`tmskills.control.tank.controller_power`). It is
the tank's own figure, never recomputed elsewhere. Integrated over a skill it is the
energy distribution, :func:`energy_from_power`.

Units are SI, the world frame is the robot base unless a name says otherwise.
"""

from __future__ import annotations

import numpy as np

SCHEMA_VERSION = 1

# What was executed.
IDENTITY = ("skill_id", "split", "surface", "friction", "pattern", "seed")

# The planned skill (x_d, orientation, xdot_d, f_d), one row per control period.
DESIRED_POSITION = ("xd_x", "xd_y", "xd_z")  # m
DESIRED_QUAT = ("qd_w", "qd_x", "qd_y", "qd_z")  # tool z into the surface
DESIRED_TWIST = ("vd_x", "vd_y", "vd_z", "wd_x", "wd_y", "wd_z")  # m/s, rad/s
DESIRED = ("t_s", *DESIRED_POSITION, *DESIRED_QUAT, *DESIRED_TWIST, "f_d_n")

# What the robot did, at the end of the period.
MEASURED_POSITION = ("x_x", "x_y", "x_z")  # pad face (TCP)
MEASURED_QUAT = ("q_w", "q_x", "q_y", "q_z")
MEASURED_TWIST = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")
WRENCH = ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")  # F/T, load-compensated, tool frame
CONTROLLER_WRENCH = ("fc_x", "fc_y", "fc_z", "fc_rx", "fc_ry", "fc_rz")  # sigma f_cntr, last tick
MEASURED = (*MEASURED_POSITION, *MEASURED_QUAT, *MEASURED_TWIST, *WRENCH, *CONTROLLER_WRENCH)

# The tank's account of the period: record column -> key of the environment's ``info``.
STEP_INFO = {
    "power_w": "power",  # the label (W), see above
    "energy_drawn_j": "energy_drawn",  # J paid by the tank in the period
    "energy_injected_j": "energy_injected",  # J put into the tank in the period
    "tank_energy_j": "tank_energy",  # J in the tank at the period's end
    "normal_force_n": "normal_force",  # mean pressing force along the tool axis (N)
    "contact": "contact",  # pad touches a surface at the period's end
    "valve": "valve",  # valve open at the period's end
}
TANK = tuple(STEP_INFO)
BOOLEAN = ("contact", "valve")

COLUMNS = IDENTITY + DESIRED + MEASURED + TANK


def energy_from_power(power_w: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """Cumulative energy E(t) (J) of a per-step power record (W) at its sample times (s).

    ``E(t_0) = 0`` and ``E(t_k) = sum_{j=1..k} P_j (t_j - t_{j-1})``: row j's power was drawn
    during the period ending at ``t_j``, so row 0 contributes nothing.
    """
    power_w = np.asarray(power_w, dtype=float)
    return np.concatenate([[0.0], np.cumsum(power_w[1:] * np.diff(np.asarray(time_s, float)))])
