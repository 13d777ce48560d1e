"""Turn one executed skill (its :class:`~tmskills.execute.Trace`) into dataset rows."""

from __future__ import annotations

import numpy as np
import pandas as pd

from tmskills.data.schema import COLUMNS
from tmskills.execute import Trace
from tmskills.skill import Skill


def trace_to_frame(trace: Trace, skill: Skill, *, skill_id: str, split: str, surface: str,
                   friction: float, pattern: str, seed: int) -> pd.DataFrame:
    n = trace.steps
    cols: dict[str, np.ndarray | object] = {
        "skill_id": skill_id, "split": split, "surface": surface, "friction": float(friction),
        "pattern": pattern, "seed": int(seed), "t_s": skill.time_s[:n],
    }
    blocks = (
        (("xd_x", "xd_y", "xd_z"), skill.position_m), (("qd_w", "qd_x", "qd_y", "qd_z"), skill.quat),
        (("vd_x", "vd_y", "vd_z", "wd_x", "wd_y", "wd_z"), skill.twist),
        (("x_x", "x_y", "x_z"), trace.pos), (("q_w", "q_x", "q_y", "q_z"), trace.quat),
        (("v_x", "v_y", "v_z", "w_x", "w_y", "w_z"), trace.twist),
        (("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm"), trace.wrench),
        (("fc_x", "fc_y", "fc_z", "fc_rx", "fc_ry", "fc_rz"), trace.f_cntr),
    )
    for names, array in blocks:
        for i, name in enumerate(names):
            cols[name] = array[:n, i]
    cols["f_d_n"] = np.full(n, skill.force_n)
    for name in ("power_w", "energy_drawn_j", "energy_injected_j", "tank_energy_j", "normal_force_n",
                 "contact", "valve"):
        cols[name] = getattr(trace, name)[:n]
    frame = pd.DataFrame(cols)
    frame["seed"] = frame["seed"].astype("int64")
    return frame[list(COLUMNS)]
