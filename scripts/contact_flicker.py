"""Does the sliding pad ever lose contact for a tick? The 1 kHz record of straight wipes on the
box and on the curved panel, over friction and speed.

Per wipe (4 s of sliding, f_d = 5 N, ticks from 0.5 s after the first contact): ticks whose
touch sensor reads < 1 N, drops (a tick >= 1 N followed by one < 1 N), and the standard
deviation of the F/T normal force the controller reads. ``--old-contact`` runs the contact as
it was before the felt's impedance (tmskills.cell.tool.PAD_SOLIMP) and the smooth height-field
contact (tmskills.cell.smooth_contact): MuJoCo's default solimp and prism-by-prism collision.

    python scripts/contact_flicker.py [--surfaces planar curved] [--frictions 0.3 0.4 0.5]
        [--speeds 0.02 0.05 0.08] [--old-contact] [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tmskills.cell import smooth_contact, tool
from tmskills.envs import WipingEnv
from tmskills.execute import execute_skill
from tmskills.skills.planner import line_across_centre, plan_on_surface

SLIDE_S = 4.0
FORCE_N = 5.0
FROM_CONTACT_S = 0.5
TOUCH_N = 1.0


def wipe(surface: str, speed_m_s: float):
    """The issue's wipes: a line across the box's centre, a planned line on the curved scan."""
    if surface == "curved":
        return plan_on_surface("curved", "line", 1, FORCE_N, speed_m_s, SLIDE_S)
    return line_across_centre(surface, FORCE_N, speed_m_s, speed_m_s * SLIDE_S)


def measure(surface: str, friction: float, speed_m_s: float, old_contact: bool) -> dict:
    env = WipingEnv(surface, friction, record_ticks=True)
    if old_contact:
        smooth_contact.unmark(env.model)
        env.model.geom_solimp[env.cell.pad_geom] = tool.MUJOCO_SOLIMP
    trace = execute_skill(env, wipe(surface, speed_m_s), tank_energy_j=200.0)
    touch, force = trace.ticks.touch_n, trace.ticks.force_n
    first = int(np.flatnonzero(touch >= TOUCH_N)[0]) + int(FROM_CONTACT_S / env.model.opt.timestep)
    touch, force = touch[first:], force[first:]
    low = touch < TOUCH_N
    return {"surface": surface, "friction": friction, "speed_m_s": speed_m_s, "ticks": int(len(touch)),
            "low_touch_pct": float(100 * low.mean()), "drops": int(np.sum(low[1:] & ~low[:-1])),
            "ft_force_std_n": float(force.std()), "ft_force_mean_n": float(force.mean()),
            "energy_j": float(trace.energy_drawn_j[:trace.steps].sum())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--surfaces", nargs="+", default=["planar", "curved"])
    p.add_argument("--frictions", type=float, nargs="+", default=[0.3, 0.4, 0.5])
    p.add_argument("--speeds", type=float, nargs="+", default=[0.02, 0.05, 0.08])
    p.add_argument("--old-contact", action="store_true",
                   help="MuJoCo's default impedance and prism-by-prism height-field contact")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    rows = [measure(s, mu, v, args.old_contact)
            for s in args.surfaces for mu in args.frictions for v in args.speeds]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'surface':8s} {'mu':>4s} {'cm/s':>5s} {'ticks':>6s} {'touch < 1 N':>11s} {'drops':>6s} "
          f"{'F/T std (N)':>11s} {'F/T mean (N)':>12s}")
    for r in rows:
        print(f"{r['surface']:8s} {r['friction']:4.1f} {100 * r['speed_m_s']:5.0f} {r['ticks']:6d} "
              f"{r['low_touch_pct']:10.2f}% {r['drops']:6d} {r['ft_force_std_n']:11.3f} {r['ft_force_mean_n']:12.3f}")


if __name__ == "__main__":
    main()
