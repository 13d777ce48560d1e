"""The same planned skill on WipingEnv and on franky-sim: force, energy, valve, and the timing.

Runs the planar line (5 N, 5 cm/s, 20 cm) and a low-budget copy of it (the tank runs dry)
through both plants with one controller (:func:`tmskills.control.ufic.control_tick`), then
prints a side-by-side table and the robot back end's per-tick timing. Each franky-sim run is
repeated (``--repeats``) to show how far two runs of the same skill differ there.

    .venv/bin/python scripts/franka_sim.py [--repeats 2] [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tmskills.budget import ScalarBudget
from tmskills.control import ContactWatch
from tmskills.envs.wiping import WipingEnv
from tmskills.execute import execute_skill, summarize
from tmskills.hardware import session
from tmskills.hardware.franka import Timing
from tmskills.hardware.sim import PAD_BELOW_EE_M, Box, SimulatedFranka
from tmskills.skills.planner import line_across_centre

FRICTION = 0.4
BUDGETS = {"200 J": 200.0, "0.3 J": 0.3}


def row(summary: dict, trace) -> dict:
    n = trace.steps
    closed = np.flatnonzero(~trace.valve[:n])
    return {
        "force_rmse_n": summary["force_rmse"],
        "mean_force_n": summary["mean_normal_force"],
        "contact_ratio": summary["contact_ratio"],
        "energy_drawn_j": summary["energy_drawn_total"],
        "valve_closed_at_s": float(trace.time_s[closed[0]]) if closed.size else None,
        "valve_closed_steps": int(closed.size),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=2, help="franky-sim runs per budget (default 2)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    skill = line_across_centre("planar")
    results = {}
    env = WipingEnv(surface="planar", friction=FRICTION)
    for label, energy in BUDGETS.items():
        trace = execute_skill(env, skill, ScalarBudget(energy, ContactWatch()))
        results[("WipingEnv", label, 0)] = row(summarize(trace), trace)
    timing = []
    with SimulatedFranka(Box(friction=FRICTION)) as sim:
        robot = session.connect(sim.hostname, simulated=True, ee_offset_m=PAD_BELOW_EE_M)
        for label, energy in BUDGETS.items():
            for k in range(args.repeats):
                reach = session.plan(robot, skill)
                run = session.execute(
                    robot, skill, sim.force, ScalarBudget(energy, ContactWatch()), reach, speed_factor=0.5, pacer=sim
                )
                results[("franky-sim", label, k)] = {**row(summarize(run.trace), run.trace), "fault": run.fault}
                timing.append(run.timing)
        missed = sim.missed_commands
    timing_summary = {**Timing.merged(timing).summary(), "simulator_missed_commands": int(missed)}
    if args.json:
        print(
            json.dumps(
                {
                    "runs": [{"plant": k[0], "budget": k[1], "repeat": k[2], **v} for k, v in results.items()],
                    "timing": timing_summary,
                }
            )
        )
        return
    print(f"planar line, f_d {skill.force_n:g} N, mu {FRICTION}, contact watch on")
    print(
        f"{'plant':<11} {'budget':>6} {'run':>3} {'RMSE N':>7} {'mean N':>7} {'contact':>7} "
        f"{'drawn J':>8} {'valve shut at':>13} {'shut steps':>10}"
    )
    for (plant, label, k), v in results.items():
        shut = "-" if v["valve_closed_at_s"] is None else f"{v['valve_closed_at_s']:.2f} s"
        rmse = "-" if v["force_rmse_n"] is None else f"{v['force_rmse_n']:.3f}"
        print(
            f"{plant:<11} {label:>6} {k:>3} {rmse:>7} {v['mean_force_n']:>7.3f} "
            f"{v['contact_ratio']:>7.3f} {v['energy_drawn_j']:>8.4f} {shut:>13} {v['valve_closed_steps']:>10}"
        )
    t = timing_summary
    print(
        f"callback compute per tick: median {t['compute_ms_median']:.3f} ms, p99 "
        f"{t['compute_ms_p99']:.3f} ms, max {t['compute_ms_max']:.3f} ms over {t['ticks']} ticks; "
        f"missed ticks {t['missed_ticks']}, simulator commands missed {t['simulator_missed_commands']}"
    )


if __name__ == "__main__":
    main()
