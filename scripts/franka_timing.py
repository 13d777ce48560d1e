"""The robot callback's own cost per 1 kHz tick, with franky-sim in another process.

``scripts/franka_sim.py`` times the callback with the simulator in the same Python process,
where franky-sim's server thread and its MuJoCo steps share the GIL with the callback: that
figure is the simulator's as much as ours. Here the simulator runs in a child process (as a
robot runs on its own controller) and this process holds only franky and the callback, as on
a robot's PC. The skill is the planar line lifted 5 cm into free space with f_d = 0 and the
robot's own external-wrench estimate as the force source (franky-sim reports 0), so the
callback's work is what it is on a robot with no F/T sensor: the state copy, the force, the
compiled tick (``tmskills.hardware.tick``), ``set_torque``.

    python scripts/franka_timing.py [--runs 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp


def _serve(ready, stop) -> None:
    from tmskills.hardware.sim import SimulatedFranka

    with SimulatedFranka(None) as sim:
        ready.put(sim.hostname)
        stop.wait()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3, help="free-space runs of 2 s (default 3)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()

    from tmskills.budget import ScalarBudget
    from tmskills.control import UficGains
    from tmskills.hardware import session
    from tmskills.hardware.force import ExternalWrenchEstimate
    from tmskills.hardware.franka import Timing
    from tmskills.hardware.sim import PAD_BELOW_EE_M
    from tmskills.skill import Skill
    from tmskills.skills.planner import line_across_centre

    line = line_across_centre("planar")
    n = int(round(2.0 / line.dt_s)) + 1
    pos = line.position_m[:n].copy()
    pos[:, 2] += 0.05
    skill = Skill(
        time_s=line.time_s[:n],
        position_m=pos,
        quat=line.quat[:n],
        twist=line.twist[:n],
        force_n=0.0,
        contact_start_s=min(line.contact_start_s, line.time_s[n - 1]),
        meta=dict(line.meta),
    )
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Queue(), ctx.Event()
    server = ctx.Process(target=_serve, args=(ready, stop), daemon=True)
    server.start()
    try:
        robot = session.connect(ready.get(timeout=120), simulated=True, ee_offset_m=PAD_BELOW_EE_M)
        runs = []
        for _ in range(args.runs):
            reach = session.plan(robot, skill)
            runs.append(
                session.execute(
                    robot,
                    skill,
                    ExternalWrenchEstimate(),
                    ScalarBudget(200.0),
                    reach,
                    speed_factor=0.5,
                    gains=UficGains(stiffness_trans=(1000.0, 1000.0, 1000.0)),
                )
            )
    finally:
        stop.set()
        server.join(timeout=30)
    out = {
        "runs": len(runs),
        "faults": [r.fault for r in runs if r.fault],
        **Timing.merged([r.timing for r in runs]).summary(),
    }
    if args.json:
        print(json.dumps(out))
        return
    print(
        f"free space, simulator in another process: {out['ticks']} ticks in {out['runs']} runs, "
        f"{out['missed_ticks']} missed, faults: {out['faults'] or 'none'}"
    )
    print(
        f"callback compute: median {out['compute_ms_median']:.3f} ms, p99 {out['compute_ms_p99']:.3f} ms, "
        f"max {out['compute_ms_max']:.3f} ms (target p99 <= 0.2 ms)"
    )


if __name__ == "__main__":
    main()
