"""The dataset's columns: one row per skill sample (100 Hz), SI units, world frame unless noted.

``power_w`` is the label: the mean power ``xdot^T f_cntr`` the energy tank paid during the
control period that ends at this row (row 0 of a skill is its start, 0 W). It is the
tank's own figure (``tmskills.control.tank.controller_power``), not recomputed here.
"""

SCHEMA_VERSION = 1

IDENTITY = ("skill_id", "split", "surface", "friction", "pattern", "seed")
DESIRED = ("t_s", "xd_x", "xd_y", "xd_z", "qd_w", "qd_x", "qd_y", "qd_z",
           "vd_x", "vd_y", "vd_z", "wd_x", "wd_y", "wd_z", "f_d_n")
MEASURED = ("x_x", "x_y", "x_z", "q_w", "q_x", "q_y", "q_z", "v_x", "v_y", "v_z", "w_x", "w_y", "w_z",
            "fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm",
            "fc_x", "fc_y", "fc_z", "fc_rx", "fc_ry", "fc_rz")
TANK = ("power_w", "energy_drawn_j", "energy_injected_j", "tank_energy_j", "normal_force_n",
        "contact", "valve")
COLUMNS = IDENTITY + DESIRED + MEASURED + TANK

# Human-readable meaning of each column group, used by the README's schema table.
DESCRIPTIONS = {
    "skill_id": "unique id `surface-mu0.4-pattern-seed`",
    "split": "`train`, `val`, `test` (curved surface, split by skill) or `zeroshot` (planar, inclined)",
    "surface, friction, pattern, seed": "what was executed (mu is Coulomb friction of pad and surface)",
    "t_s": "time since the skill's start, s (every 0.01 s)",
    "xd_x..z, qd_w..z": "desired pad-face position x_d (m) and orientation (quaternion w,x,y,z)",
    "vd_x..z, wd_x..z": "desired twist xdot_d: linear (m/s), angular (rad/s)",
    "f_d_n": "desired normal force f_d, N (constant per skill)",
    "x_*, q_*, v_*, w_*": "measured pad-face pose and twist",
    "fx_n..tz_nm": "load-compensated F/T wrench the tool exerts, tool frame (N, N m)",
    "fc_x..fc_rz": "controller wrench sigma*f_cntr at the step's last 1 kHz tick (N, N m)",
    "power_w": "label: mean tank power xdot^T f_cntr in the 10 ms step ending here, W",
    "energy_drawn_j, energy_injected_j, tank_energy_j": "tank bookkeeping of that step, J",
    "normal_force_n": "mean pressing force along the tool axis in that step, N",
    "contact, valve": "pad touches the surface / tank valve open, at the step's end",
}
