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

import mujoco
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


def make_env(surface: str, friction: float, old_contact: bool, **kwargs) -> WipingEnv:
    env = WipingEnv(surface, friction, **kwargs)
    if old_contact:
        smooth_contact.unmark(env.model)
        env.model.geom_solimp[env.cell.pad_geom] = tool.MUJOCO_SOLIMP
    return env


def measure(surface: str, friction: float, speed_m_s: float, old_contact: bool) -> dict:
    env = make_env(surface, friction, old_contact, record_ticks=True)
    trace = execute_skill(env, wipe(surface, speed_m_s), tank_energy_j=200.0)
    touch, force = trace.ticks.touch_n, trace.ticks.force_n
    first = int(np.flatnonzero(touch >= TOUCH_N)[0]) + int(FROM_CONTACT_S / env.model.opt.timestep)
    touch, force = touch[first:], force[first:]
    low = touch < TOUCH_N
    return {
        "surface": surface,
        "friction": friction,
        "speed_m_s": speed_m_s,
        "ticks": int(len(touch)),
        "low_touch_pct": float(100 * low.mean()),
        "drops": int(np.sum(low[1:] & ~low[:-1])),
        "ft_force_std_n": float(force.std()),
        "ft_force_mean_n": float(force.mean()),
        "energy_j": float(trace.energy_drawn_j[: trace.steps].sum()),
    }


def pad_contacts(env: WipingEnv) -> list[tuple[float, float, float]]:
    """(depth mm, normal's z, normal force N) of each contact of the pad, now."""
    m, d, pad = env.model, env.data, env.cell.pad_geom
    force = np.zeros(6)
    rows = []
    for j in range(d.ncon):
        c = d.contact[j]
        if pad in (c.geom1, c.geom2):
            mujoco.mj_contactForce(m, d, j, force)
            rows.append((1e3 * c.dist, abs(c.frame[2]), force[0]))
    return rows


def show_contacts(surface: str, friction: float, speed_m_s: float, old_contact: bool, drops: int = 4):
    """The pad's contacts at the end of each control step, two steps either side of a drop:
    what exists before, during and after one."""
    env = make_env(surface, friction, old_contact)
    skill = wipe(surface, speed_m_s)
    env.reset(seed=0, options={"skill": skill, "tank_energy_j": 200.0})
    action = np.zeros(env.action_space.shape)
    steps = []
    for _ in range(len(skill) - 1):
        env.step(action)
        steps.append(pad_contacts(env))
    touched = [k for k, contacts in enumerate(steps) if contacts]
    if not touched:
        print("the pad never touched")
        return
    start = touched[0] + int(FROM_CONTACT_S / env.control_period_s)
    sliding = steps[start:]
    empty = [k for k in range(start, len(steps)) if not steps[k]]
    shallowest = [max(depth for depth, _, _ in c) for c in sliding if c]
    print(
        f"{surface}, mu {friction}, {100 * speed_m_s:g} cm/s, {len(sliding)} steps from "
        f"{FROM_CONTACT_S} s after first contact: {len(empty)} end without a pad contact; "
        f"{min(map(len, sliding))}-{max(map(len, sliding))} contacts a step, the shallowest "
        f"{min(shallowest):+.3f} .. {max(shallowest):+.3f} mm"
    )
    empty = empty[:drops]
    for k in empty:
        for i in range(k - 2, min(k + 3, len(steps))):
            contacts = steps[i]
            text = "-"
            if contacts:
                depth, nz, fn = np.array(contacts).T
                text = (
                    f"depth {depth.min():+.3f} .. {depth.max():+.3f} mm, lowest |n_z| {nz.min():.2f}, "
                    f"normal force {fn.sum():.2f} N"
                )
            print(f"  {i * env.control_period_s:6.2f} s: {len(contacts):2d} contacts  {text}")
        print()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--surfaces", nargs="+", default=["planar", "curved"])
    p.add_argument("--frictions", type=float, nargs="+", default=[0.3, 0.4, 0.5])
    p.add_argument("--speeds", type=float, nargs="+", default=[0.02, 0.05, 0.08])
    p.add_argument(
        "--old-contact", action="store_true", help="MuJoCo's default impedance and prism-by-prism height-field contact"
    )
    view = p.add_mutually_exclusive_group()
    view.add_argument("--json", action="store_true")
    view.add_argument(
        "--contacts", action="store_true", help="the pad's contacts around the drops of one wipe (the cause)"
    )
    args = p.parse_args()
    if args.contacts:
        show_contacts(args.surfaces[0], args.frictions[0], args.speeds[0], args.old_contact)
        return
    rows = [measure(s, mu, v, args.old_contact) for s in args.surfaces for mu in args.frictions for v in args.speeds]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        f"{'surface':8s} {'mu':>4s} {'cm/s':>5s} {'ticks':>6s} {'touch < 1 N':>11s} {'drops':>6s} "
        f"{'F/T std (N)':>11s} {'F/T mean (N)':>12s}"
    )
    for r in rows:
        print(
            f"{r['surface']:8s} {r['friction']:4.1f} {100 * r['speed_m_s']:5.0f} {r['ticks']:6d} "
            f"{r['low_touch_pct']:10.2f}% {r['drops']:6d} {r['ft_force_std_n']:11.3f} {r['ft_force_mean_n']:12.3f}"
        )


if __name__ == "__main__":
    main()
