"""Run a planned skill on a Franka (or franky-sim with --sim) with the simulation's controller."""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import nullcontext

from tmskills.errors import UserError
from tmskills.limits import TANK_ENERGY_J, check_range

HELP = "run a CSV skill on a Franka through franky (--sim: on franky-sim, --dry-run: check only)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", help="the robot's address (FCI enabled in Desk); not with --sim")
    p.add_argument("--skill", required=True, help="the CSV skill to run (tmskills plan writes them)")
    p.add_argument("--model", help="a training run: inject the learned energy schedule "
                                   "(default: the whole --tank-energy at the start)")
    p.add_argument("--tank-energy", type=float, default=200.0,
                   help="initial tank energy in J without --model (default 200)")
    p.add_argument("--friction", type=float, default=0.4,
                   help="the surface's Coulomb friction as far as known (default 0.4): recorded with "
                        "the run, and an input of friction-aware models")
    p.add_argument("--record", help="add the run to this record folder (a dataset: load_dataset, train)")
    p.add_argument("--split", default="train", help="the recorded run's split: train, val or test")
    p.add_argument("--dry-run", action="store_true", help="check reach and limits, print the plan, move nothing")
    p.add_argument("--sim", action="store_true", help="start franky-sim on 127.0.0.1 with a box to wipe")
    p.add_argument("--speed-factor", type=float, default=0.1,
                   help="the joint motion to the start, as a fraction of the robot's limits (default 0.1)")
    p.add_argument("--max-delta-tau", type=float, default=1.0,
                   help="franky's torque-rate limit in N m per tick (default 1)")
    p.add_argument("--ee-offset", type=float, default=None,
                   help="pad face below the configured EE frame, m (default 0; --sim: its pad's 0.03)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from tmskills.hardware.sim import PAD_BELOW_EE_M, Box, SimulatedFranka, require_franky
    require_franky()
    if bool(args.sim) == bool(args.host):
        raise UserError("give --host HOST (a robot) or --sim (franky-sim), not both or neither")
    check_range("--tank-energy", args.tank_energy, *TANK_ENERGY_J, unit="J")
    check_range("--friction", args.friction, 0.0, 2.0, low_open=True)
    check_range("--speed-factor", args.speed_factor, 0.0, 1.0, low_open=True)
    check_range("--max-delta-tau", args.max_delta_tau, 0.0, 10.0, low_open=True, unit="N m")
    from tmskills.io import check_writable
    from tmskills.skills.csv_io import load_skill_csv
    skill = load_skill_csv(args.skill)
    if args.record:
        check_writable("--record", args.record, directory=True)
    budget = _budget(args, skill)
    offset = args.ee_offset if args.ee_offset is not None else (PAD_BELOW_EE_M if args.sim else 0.0)
    check_range("--ee-offset", offset, -0.3, 0.3, unit="m")
    with (SimulatedFranka(Box(friction=args.friction)) if args.sim else nullcontext()) as sim:
        return _session(args, skill, budget, sim, offset)


def _budget(args, skill):
    from tmskills.budget import ScalarBudget
    from tmskills.control import ContactWatch
    if not args.model:
        return ScalarBudget(args.tank_energy, ContactWatch())
    from tmskills.learn.evaluate import load_estimator
    from tmskills.morph.budgets import Rollout, make_budget
    return make_budget("learned", Rollout(skill, args.friction, load_estimator(args.model).predict_power))


def _session(args, skill, budget, sim, offset) -> int:
    import franky
    from tmskills.execute import summarize
    from tmskills.hardware import record, session
    from tmskills.hardware.force import ExternalWrenchEstimate
    try:
        robot = session.connect(sim.hostname if sim else args.host, simulated=sim is not None,
                                ee_offset_m=offset)
    except franky.NetworkException as exc:
        raise UserError(f"cannot reach the robot at {args.host or sim.hostname}: {exc}") from None
    reach = session.plan(robot, skill)
    say = (lambda text: None) if args.json else print
    say(f"skill: {len(skill)} steps, {skill.duration_s:.2f} s, f_d {skill.force_n:g} N; {reach.describe()}")
    if args.dry_run:
        if args.json:
            print(json.dumps({"dry_run": True, "steps": len(skill), "q_start": reach.q_start.tolist(),
                              "min_limit_distance_rad": reach.min_limit_distance_rad,
                              "min_manipulability": reach.min_manipulability}))
        return 0
    force = sim.force if sim else ExternalWrenchEstimate()
    pacer = sim if sim is not None and sim.lockstep else None   # the same run twice: same bits
    result = session.execute(robot, skill, force, budget, reach, speed_factor=args.speed_factor,
                             max_delta_tau_nm=args.max_delta_tau, pacer=pacer)
    summary = {**summarize(result.trace), **result.timing.summary()}
    if sim is not None:
        summary["missed_commands"] = sim.missed_commands
    if args.record:
        summary["record"] = str(record.append_run(args.record, result, skill, split=args.split,
                                                  friction=args.friction,
                                                  source={"host": args.host or "franky-sim"}))
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:>22}: {value}")
    if result.fault:
        print(f"tmskills franka: stopped safely: {result.fault}", file=sys.stderr)
        return 130 if "interrupted" in result.fault else 1
    return 0
