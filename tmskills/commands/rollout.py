"""Execute one wipe (a straight line across the surface centre, or a CSV skill) and summarise it."""

from __future__ import annotations

import argparse
import json

from tmskills.envs.wiping import WipingEnv
from tmskills.errors import UserError
from tmskills.execute import execute_skill, summarize
from tmskills.io import check_writable
from tmskills.limits import FORCE_N, SPEED_M_S, TANK_ENERGY_J, check_range

HELP = "execute one wipe and print its summary (force, contact, energy, tank)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--surface", default="planar", help="planar, inclined or curved (default planar)")
    p.add_argument("--friction", type=float, default=0.4, help="Coulomb friction mu (default 0.4)")
    p.add_argument("--force", type=float, default=5.0, help="desired normal force f_d in N (default 5)")
    p.add_argument("--speed", type=float, default=0.05, help="wiping speed in m/s (default 0.05)")
    p.add_argument("--tank-energy", type=float, default=200.0, help="initial tank energy in J (default 200)")
    p.add_argument("--skill", help="a CSV skill to execute instead of the straight line")
    p.add_argument("--plot", help="write force / power / tank-energy plot to this PNG")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    check_range("--tank-energy", args.tank_energy, *TANK_ENERGY_J, unit="J")
    check_range("--friction", args.friction, 0.0, 2.0, low_open=True)
    if args.plot:
        check_writable("--plot", args.plot)
    if args.skill:
        from tmskills.skills.csv_io import load_skill_csv

        skill = load_skill_csv(args.skill, surface=args.surface)
    else:
        from tmskills.skills.planner import line_across_centre

        check_range("--force", args.force, *FORCE_N, unit="N")
        check_range("--speed", args.speed, *SPEED_M_S, low_open=True, unit="m/s")
        skill = line_across_centre(args.surface, force_n=args.force, speed_m_s=args.speed)
    env = WipingEnv(surface=args.surface, friction=args.friction)
    if skill.duration_s > env.max_episode_s:  # it would be cut short and pass for a whole wipe
        raise UserError(
            f"{args.skill}: the skill lasts {skill.duration_s:.2f} s, longer than a "
            f"rollout's {env.max_episode_s:g} s episode; plan a shorter one"
        )
    trace = execute_skill(env, skill, tank_energy_j=args.tank_energy)
    summary = {"surface": args.surface, "friction": args.friction, "force_d": skill.force_n, **summarize(trace)}
    if args.plot:
        from tmskills.plots import plot_traces

        title = f"{args.surface}, mu={args.friction}, f_d={skill.force_n:g} N, tank {args.tank_energy:g} J"
        summary["plot"] = str(plot_traces([trace], [f"{args.tank_energy:g} J"], args.plot, title))
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:>22}: {value}")
    return 0
