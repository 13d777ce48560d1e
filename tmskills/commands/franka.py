"""Run a planned skill on a Franka (or franky-sim with --sim) with the simulation's controller.

Everything a run needs is checked before the robot moves (flags, the skill, the record folder,
the model and its calibration, the simulator's port); what can only go wrong while it moves
(a limit, a halt, a signal, franky's errors) ends in a safe stop and one line.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
from contextlib import nullcontext
from importlib.resources import files

from tmskills.errors import UserError
from tmskills.limits import TANK_ENERGY_J, check_range

HELP = "run a CSV skill on a Franka through franky (--sim: on franky-sim, --dry-run: check only)"

SPEED_FACTOR_MIN = 0.01  # 1 % of the robot's limits: slower reaches no start in reasonable
# time, and near 1e-9 franky's motion planner fails (error -101)
DEFAULT_MARGIN = 0.10  # --model without a stored calibration: the schedule's +10 %
REALTIME_DOCS = "docs/franka.md, 'On a real robot: what to do first'"
SIM_PORT = 1337  # libfranka's command port, which franky-sim binds on 127.0.0.1


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", help="the robot's address (FCI enabled in Desk); not with --sim")
    p.add_argument("--skill", help="the CSV skill to run (tmskills plan writes them)")
    p.add_argument(
        "--model",
        help="a training run: inject the learned energy schedule, with the "
        "margin of its stored calibration (tmskills calibrate; without "
        "one +10 %%) (default: the whole --tank-energy at the start)",
    )
    p.add_argument(
        "--tank-energy", type=float, default=200.0, help="initial tank energy in J without --model (default 200)"
    )
    p.add_argument(
        "--tank-max",
        type=float,
        default=None,
        help="the tank's ceiling in J: energy beyond it is not stored (default 1000)",
    )
    p.add_argument(
        "--friction",
        type=float,
        default=0.4,
        help="the surface's Coulomb friction as far as known (default 0.4): recorded with "
        "the run, and an input of friction-aware models",
    )
    p.add_argument("--record", help="add the run to this record folder (a dataset: load_dataset, train)")
    p.add_argument(
        "--split", default=None, help="the recorded run's split: train (default), val or test; only with --record"
    )
    p.add_argument("--dry-run", action="store_true", help="check reach and limits, print the plan, move nothing")
    p.add_argument("--sim", action="store_true", help="start franky-sim on 127.0.0.1 with a box to wipe")
    p.add_argument(
        "--speed-factor",
        type=float,
        default=0.1,
        help="the joint motion to the start, as a fraction of the robot's limits "
        f"({SPEED_FACTOR_MIN:g}-1, default 0.1)",
    )
    p.add_argument(
        "--max-delta-tau", type=float, default=1.0, help="franky's torque-rate limit in N m per tick (default 1)"
    )
    p.add_argument(
        "--ee-offset",
        type=float,
        default=None,
        help="pad face below the configured EE frame, m (default 0; --sim: its pad's 0.03)",
    )
    p.add_argument(
        "--force-limit",
        type=float,
        default=None,
        help="stop when the pad pushes harder than this, N (default: 3 x f_d, at least f_d + 10, at most 100)",
    )
    p.add_argument(
        "--depth-limit",
        type=float,
        default=None,
        help="stop when the pad face is this far beyond (or, touching, short of) the "
        "planned surface, m (default 0.02; 0: off, for contact-loss experiments)",
    )
    p.add_argument(
        "--no-watch", action="store_true", help="run without the contact watch (the safety experiments' baseline)"
    )
    p.add_argument("--box-centre", default=None, metavar="X,Y", help="--sim: the box's centre, m (default 0.52,0)")
    p.add_argument(
        "--box-size",
        default=None,
        metavar="SX,SY",
        help="--sim: the box's size, m (default 0.4,0.4); an edge the skill crosses is a drop-off",
    )
    p.add_argument(
        "--board-drop",
        type=float,
        default=None,
        metavar="M",
        help="--sim: a board this far below the box's top, 0.3 m past its y edges (e.g. 0.12)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    actions = p.add_subparsers(
        dest="franka_action", metavar="collect", description="tmskills franka collect ...: record a collection config"
    )
    c = actions.add_parser("collect", help=COLLECT_HELP, description=COLLECT_HELP)
    c.add_argument("--host", help="the robot's address (FCI enabled in Desk); not with --sim")
    c.add_argument("--sim", action="store_true", help="on franky-sim (127.0.0.1, its box)")
    c.add_argument(
        "--config",
        default=str(DEFAULT_ROBOT_CONFIG),
        help="the collection config (TOML, as tmskills collect's; default configs/collect_robot.toml)",
    )
    c.add_argument("--quick", action="store_true", help="= --preset quick: three short runs")
    c.add_argument("--preset", help="a preset of the config (quick)")
    c.add_argument("--out", help="the record folder (default: the config's out)")
    c.add_argument(
        "--resume", action="store_true", help="continue an interrupted collection with its next planned skill"
    )
    c.add_argument(
        "--speed-factor",
        type=float,
        default=0.1,
        help=f"the joint motion to each start ({SPEED_FACTOR_MIN:g}-1, default 0.1)",
    )
    c.add_argument(
        "--ee-offset",
        type=float,
        default=None,
        help="pad face below the configured EE frame, m (default 0; --sim: its pad's 0.03)",
    )
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.add_argument("--json", action="store_true", help="print the outcome as one JSON object")


COLLECT_HELP = (
    "record a whole collection config on a Franka or franky-sim (--sim): planned skills, "
    "splits from the config, resumable, a dataset with its manifest"
)
DEFAULT_ROBOT_CONFIG = files("tmskills.configs") / "collect_robot.toml"


def run(args: argparse.Namespace) -> int:
    from tmskills.hardware.franka import DEPTH_LIMIT_M, RunLimits
    from tmskills.hardware.sim import PAD_BELOW_EE_M, Box, SimulatedFranka, require_franky

    if getattr(args, "franka_action", None) == "collect":
        return run_collect(args)
    require_franky()
    if bool(args.sim) == bool(args.host):
        raise UserError("give --host HOST (a robot) or --sim (franky-sim), not both or neither")
    if not args.skill:
        raise UserError(
            "give --skill F.csv (the skill to run), or record a collection config with tmskills franka collect"
        )
    _refuse_empty(args, "record", "model")
    check_range("--tank-energy", args.tank_energy, *TANK_ENERGY_J, unit="J")
    check_range("--friction", args.friction, 0.0, 2.0, low_open=True)
    check_range("--speed-factor", args.speed_factor, SPEED_FACTOR_MIN, 1.0)
    check_range("--max-delta-tau", args.max_delta_tau, 0.0, 10.0, low_open=True, unit="N m")
    tank_max = _tank_max(args)
    split = _split(args)
    from tmskills.io import check_writable
    from tmskills.skills.csv_io import load_skill_csv

    skill = load_skill_csv(args.skill)
    if args.sim:
        _check_sim_surface(args.skill, skill)
    force_limit = None
    if args.force_limit is not None:
        force_limit = check_range("--force-limit", args.force_limit, skill.force_n, 1000.0, low_open=True, unit="N")
    depth = (
        DEPTH_LIMIT_M
        if args.depth_limit is None
        else check_range("--depth-limit", args.depth_limit, 0.0, 0.3, unit="m")
    )
    box = _box(args, Box)
    limits = RunLimits(force_n=force_limit, depth_m=depth)
    if args.model and args.tank_energy != 200.0:
        raise UserError(
            "--tank-energy is the scalar budget's; with --model the learned schedule fills the tank: drop one"
        )
    if args.record:
        if args.dry_run:
            raise UserError("--record with --dry-run: a dry run moves and records nothing; drop one")
        from tmskills.hardware import record

        check_writable("--record", args.record, directory=True)
        try:
            record.check_target(args.record)
        except UserError as exc:
            raise UserError(f"--record {exc}") from None
    budget, margin = _budget(args, skill)
    offset = args.ee_offset if args.ee_offset is not None else (PAD_BELOW_EE_M if args.sim else 0.0)
    check_range("--ee-offset", offset, -0.3, 0.3, unit="m")
    if args.sim:
        _check_sim_port()
    run_args = {"split": split, "tank_max": tank_max, "limits": limits, "margin": margin}
    for attempt in range(2):
        try:
            simulator = SimulatedFranka(box) if args.sim else nullcontext()
            with simulator as sim:
                return _session(args, skill, budget, sim, offset, **run_args)
        except _MoveTimedOut as exc:
            if attempt == 0:  # the connection is dead: a fresh one (and a fresh simulator)
                print(
                    f"tmskills franka: note: the move to the start timed out in libfranka ({exc}); connecting again",
                    file=sys.stderr,
                )
                continue
            raise UserError(
                f"the move to the start timed out twice in libfranka ({exc}): check the "
                f"network link (a direct cable, no other traffic) and try again"
            ) from None
        except OSError as exc:
            if "available hostname" in str(exc):
                raise UserError(
                    f"--sim: 127.0.0.1:{SIM_PORT} is taken (another franky-sim or libfranka "
                    f"server runs here): stop it or wait for it to end"
                ) from None
            raise
    raise AssertionError("not reached: the second attempt returns or raises")


def _check_sim_surface(path, skill) -> None:
    """franky-sim's box is the planar cell's surface: a skill planned on another one (its CSV's
    meta says which) starts inside or above the box (an inclined line: the move to the start
    pressed the pad in at 141 N) and its record would label the box's energy as that surface's."""
    from tmskills.hardware.collection import SIM_SURFACE

    planned_on = skill.meta.get("surface")
    if planned_on is not None and planned_on != SIM_SURFACE:
        raise UserError(
            f"--skill {path} was planned on {planned_on!r}; franky-sim's box is the {SIM_SURFACE!r} "
            f"surface: plan it there (tmskills plan --surface {SIM_SURFACE})"
        )


def _refuse_empty(args, *names: str) -> None:
    """A flag given as "" (an unset shell variable, say) is refused, not read as left out:
    ``--record ""`` would otherwise run the robot and record nothing, ``--model ""`` run the
    scalar budget instead of the model asked for."""
    for name in names:
        value = getattr(args, name, None)
        if value is not None and not str(value).strip():
            flag, what = "--" + name.replace("_", "-"), "training run" if name == "model" else "folder"
            raise UserError(f"{flag} is empty; give a {what} or leave {flag} out")


class _MoveTimedOut(Exception):
    """libfranka's "UDP receive: Timeout" in the move to the start: nothing ran, connect again."""


def _tank_max(args) -> float:
    from tmskills.control.tank import TANK_MAX_J

    if args.tank_max is None:
        tank_max = max(TANK_MAX_J, args.tank_energy)
    else:
        tank_max = check_range("--tank-max", args.tank_max, 0.0, TANK_ENERGY_J[1], low_open=True, unit="J")
    if args.tank_energy > tank_max and not args.model:  # with --model the schedule fills the tank
        raise UserError(
            f"--tank-energy {args.tank_energy:g} J is above the tank's ceiling --tank-max "
            f"{tank_max:g} J: lower --tank-energy or raise --tank-max"
        )
    return tank_max


def _box(args, Box):
    """franky-sim's box from --box-centre, --box-size and --board-drop (only with --sim)."""
    given = [
        f
        for f, v in (
            ("--box-centre", args.box_centre),
            ("--box-size", args.box_size),
            ("--board-drop", args.board_drop),
        )
        if v is not None
    ]
    if given and not args.sim:
        raise UserError(f"{given[0]} shapes franky-sim's scene: give --sim, or leave it out for a robot")
    default = Box(friction=args.friction)
    centre = default.centre_xy if args.box_centre is None else _pair("--box-centre", args.box_centre, -1.0, 1.0)
    size = (
        (2 * default.half_size_xy[0], 2 * default.half_size_xy[1])
        if args.box_size is None
        else _pair("--box-size", args.box_size, 0.0, 1.0, low_open=True)
    )
    drop = (
        None
        if args.board_drop is None
        else check_range("--board-drop", args.board_drop, 0.0, default.top_z, low_open=True, high_open=True, unit="m")
    )
    if centre[0] - size[0] / 2 < 0.15:
        raise UserError(
            f"--box-centre/--box-size: the box reaches x = {centre[0] - size[0] / 2:.2f} m, "
            f"into the robot's base (keep x - SX/2 >= 0.15 m)"
        )
    return Box(centre_xy=centre, half_size_xy=(size[0] / 2, size[1] / 2), friction=args.friction, board_drop_m=drop)


def _pair(name: str, text: str, low: float, high: float, **bounds) -> tuple[float, float]:
    parts = str(text).split(",")
    if len(parts) != 2:
        raise UserError(f"{name} takes two numbers separated by a comma (e.g. 0.52,0), got {text!r}")
    first, second = (check_range(name, p.strip(), low, high, unit="m", **bounds) for p in parts)
    return first, second


def _split(args) -> str:
    from tmskills.hardware.record import SPLITS

    if args.split is None:
        return "train"
    if args.split not in SPLITS:
        raise UserError(f"--split must be one of {', '.join(SPLITS)}, got {args.split!r}")
    if not args.record:
        raise UserError("--split names the recorded run's split: give --record DIR too")
    if args.dry_run:
        raise UserError("--split with --dry-run: a dry run records nothing")
    return args.split


def _check_sim_port() -> None:
    """franky-sim binds 127.0.0.1:1337; a second one fails deep inside with an OSError."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        taken = s.connect_ex(("127.0.0.1", SIM_PORT)) == 0
    if taken:
        raise UserError(
            f"--sim: 127.0.0.1:{SIM_PORT} is taken (another franky-sim or libfranka "
            f"server runs here): stop it or wait for it to end"
        )


def _budget(args, skill):
    """The run's budget and, with --model, the schedule's margin and where it came from."""
    from tmskills.budget import ScalarBudget
    from tmskills.control import ContactWatch

    if not args.model:
        return ScalarBudget(args.tank_energy, None if args.no_watch else ContactWatch()), None
    from tmskills.learn.checkpoint import model_file
    from tmskills.learn.evaluate import load_estimator
    from tmskills.morph.budgets import Rollout, make_budget
    from tmskills.morph.calibration import load_calibration

    path = model_file(args.model)
    estimator = load_estimator(path)
    calibration = load_calibration(path)
    if calibration is None:
        margin = {"margin": DEFAULT_MARGIN, "source": "default (the model has no calibration)"}
        print(
            f"tmskills franka: note: {path} has no calibration (tmskills calibrate): the schedule "
            f"uses the default +{100 * DEFAULT_MARGIN:g} % margin",
            file=sys.stderr,
        )
    else:
        margin = {"margin": float(calibration.margin), "source": "calibration"}
    rollout = Rollout(skill, args.friction, estimator.predict_power, schedule_options={"margin": margin["margin"]})
    return make_budget("learned_no_detector" if args.no_watch else "learned", rollout), margin


def _connect(args, sim, offset):
    import franky

    from tmskills.hardware import session

    host = sim.hostname if sim else args.host
    try:
        return session.connect(host, simulated=sim is not None, ee_offset_m=offset)
    except franky.RealtimeException as exc:
        raise UserError(
            f"--host {host}: libfranka needs a real-time kernel (PREEMPT_RT) and the rights "
            f"to use it; this one has none ({exc}); see {REALTIME_DOCS}"
        ) from None
    except franky.NetworkException as exc:
        raise UserError(f"cannot reach the robot at {host}: {exc}") from None


def _session(args, skill, budget, sim, offset, *, split, tank_max, limits, margin) -> int:
    import franky

    from tmskills.control import UficGains
    from tmskills.hardware import record, session
    from tmskills.hardware.force import ExternalWrenchEstimate

    robot = _connect(args, sim, offset)
    reach = session.plan(robot, skill)
    say = (lambda text: None) if args.json else print
    say(f"skill: {len(skill)} steps, {skill.duration_s:.2f} s, f_d {skill.force_n:g} N; {reach.describe()}")
    if args.dry_run:
        if args.json:
            print(
                json.dumps(
                    {
                        "dry_run": True,
                        "steps": len(skill),
                        "q_start": reach.q_start.tolist(),
                        "min_limit_distance_rad": reach.min_limit_distance_rad,
                        "min_manipulability": reach.min_manipulability,
                    }
                )
            )
        return 0
    force = sim.force if sim else ExternalWrenchEstimate()
    pacer = sim if sim is not None and sim.lockstep else None  # the same run twice: same bits
    timed_out = None
    try:
        result = session.execute(
            robot,
            skill,
            force,
            budget,
            reach,
            speed_factor=args.speed_factor,
            max_delta_tau_nm=args.max_delta_tau,
            pacer=pacer,
            limits=limits,
            gains=UficGains(tank_max_j=tank_max),
        )
    except KeyboardInterrupt as exc:  # before the torque loop: nothing ran to record
        name = getattr(exc, "name", "Ctrl-C")
        print(
            f"tmskills franka: stopped safely ({name}) before the torque loop began; nothing recorded", file=sys.stderr
        )
        return 128 + getattr(exc, "signum", 2)
    except (franky.Exception, RuntimeError) as exc:  # franky's errors in the move to the start
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if "Motion planner failed" in text:
            raise UserError(
                f"--speed-factor {args.speed_factor:g}: franky's motion planner refused the "
                f"move to the start ({text}); try 0.1"
            ) from None
        if session.UDP_TIMEOUT not in text:
            raise UserError(
                f"the move to the start failed, the robot is stopped: {type(exc).__name__}: {text}"
            ) from None
        timed_out = text
    if timed_out is not None:
        robot = None  # the dead connection goes before the simulator does (the caller retries)
        raise _MoveTimedOut(timed_out)
    summary = _summary(result, skill, margin)
    if sim is not None:
        summary["missed_commands"] = sim.missed_commands
    if args.record:
        summary["record"] = str(
            record.append_run(
                args.record,
                result,
                skill,
                split=split,
                friction=args.friction,
                source={"host": args.host or "franky-sim"},
                plan=record.plan_identity(args.skill, skill),
            )
        )
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:>22}: {value}")
    if result.fault:
        print(f"tmskills franka: stopped safely: {result.fault}", file=sys.stderr)
        if result.fault.startswith("interrupted"):
            return {"interrupted (SIGTERM)": 143, "interrupted (SIGHUP)": 129}.get(result.fault, 130)
        return 1
    return 0


def _summary(result, skill, margin) -> dict:
    """The simulator's rollout summary (:func:`tmskills.execute.summarize`), with completion and
    halts as the safety experiments count them, the run's limits, the tank's ceiling and timing."""
    from dataclasses import replace

    from tmskills.execute import summarize
    from tmskills.morph.experiments import completed_for_good, tracking_metrics

    trace, info = result.trace, result.info
    summary = summarize(trace)  # the ceiling's refused energy and E_max are the Trace's
    summary["completed_first_close"] = summary["completed"]
    # The skill's progress: the share done before the valve shut for good, a halt or a fault
    # (a valve that shuts and opens again, as a schedule's does, is not the end of the skill).
    summary["completed"] = completed_for_good(trace)
    # The 1 kHz ticks with the valve shut, over the contact phase, as the safety experiments
    # count them: a schedule that shuts the valve briefly and reopens it still completes.
    if len(result.ticks):
        summary["valve_shut_ratio"] = tracking_metrics(replace(trace, ticks=result.ticks))["valve_shut_ratio"]
    else:
        summary["valve_shut_ratio"] = None
    summary.update(
        {
            "halted": trace.halted_at_s is not None,
            "halted_at_s": trace.halted_at_s,
            "halted_by": "contact watch" if trace.halted_at_s is not None else None,
            "ended_by": ("fault" if result.fault else "halt" if trace.halted_at_s is not None else "end"),
            "peak_force": info.get("peak_force_n"),
            "force_limit": info.get("force_limit_n"),
            "deepest_beyond_plan_m": _deepest_beyond_plan_m(trace),
        }
    )
    if margin is not None:
        summary["margin"], summary["margin_source"] = margin["margin"], margin["source"]
    summary.update(result.timing.summary())
    return summary


def _deepest_beyond_plan_m(trace) -> float:
    """How far the TCP went beyond the planned pose along the tool axis (m, > 0 deeper), at
    the recorded 10 ms rows: a fall after contact loss, or a pad pressed too deep."""
    from tmskills.cell.geometry import quat_to_mat

    n = trace.steps
    depth = [float((trace.pos[k] - trace.desired_pos[k]) @ quat_to_mat(trace.quat[k])[:, 2]) for k in range(n)]
    return max(depth) if depth else 0.0


# --------------------------------------------------------------------------- franka collect
def run_collect(args: argparse.Namespace) -> int:
    """``tmskills franka collect``: every check first, then one connection for all the runs
    (:func:`tmskills.hardware.collection.record_collection`)."""
    from tmskills.data import load_config
    from tmskills.hardware import collection
    from tmskills.hardware.sim import PAD_BELOW_EE_M, require_franky
    from tmskills.io import check_writable

    require_franky()
    if bool(args.sim) == bool(args.host):
        raise UserError("give --host HOST (a robot) or --sim (franky-sim), not both or neither")
    if args.quick and args.preset and args.preset != "quick":
        raise UserError(f"--quick is --preset quick; drop one (got --preset {args.preset})")
    config = load_config(args.config, preset="quick" if args.quick else args.preset, out=args.out)
    collection.check_config(config, simulated=args.sim)
    check_range("--speed-factor", args.speed_factor, SPEED_FACTOR_MIN, 1.0)
    offset = args.ee_offset if args.ee_offset is not None else (PAD_BELOW_EE_M if args.sim else 0.0)
    check_range("--ee-offset", offset, -0.3, 0.3, unit="m")
    out = check_writable("--out", config.out, directory=True)
    from tmskills.data.config import jobs_for

    collection.runs_done(out, config, jobs_for(config), args.resume)  # refused here, not later
    if args.sim:
        _check_sim_port()
    runner = _Runner(args, config, offset)
    outcome = collection.record_collection(
        config,
        out,
        runner,
        resume=args.resume,
        progress=not args.no_progress,
        source={"host": args.host or "franky-sim"},
    )
    m = outcome.manifest
    done = len(m.get("runs", []))
    report = {
        "out": str(out),
        "config_hash": config.data_hash(),
        "runs_recorded_now": outcome.recorded,
        "runs_done": done,
        "skills_planned": outcome.planned,
        "complete": bool(m.get("complete")),
        "skills_kept": m.get("skills_kept", 0),
        "skills_rejected": m.get("skills_rejected", {}),
        "splits": m.get("splits", {}),
        "stopped_by": outcome.stopped_by,
        "missed_commands": runner.missed_commands,
    }
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"runs {done} of {outcome.planned} planned ({outcome.recorded} now): kept "
            f"{report['skills_kept']}, rejected {len(report['skills_rejected'])}; splits {report['splits']}"
        )
        for sid, why in report["skills_rejected"].items():
            print(f"  rejected {sid}: {why}")
        print(f"wrote {out}" + ("" if report["complete"] else " (incomplete: --resume continues it)"))
    if outcome.stopped_by is not None:
        print(
            f"tmskills franka collect: stopped safely ({outcome.stopped_by}); {done} of "
            f"{outcome.planned} runs recorded, the one cut short is not: --resume continues with it",
            file=sys.stderr,
        )
        return {"SIGTERM": 143, "SIGHUP": 129}.get(outcome.stopped_by, 130)
    return 0


class _Runner:
    """The collection's robot: one connection (and with --sim one franky-sim) for every run;
    each run as ``tmskills franka --skill`` runs one (the config's tank energy, the contact
    watch, the default limits). After libfranka's UDP timeout in a move to the start it
    connects again (a fresh simulator) and tries the skill once more, as the command does."""

    def __init__(self, args, config, offset):
        self.args, self.config, self.offset = args, config, offset
        self.sim = self.robot = None
        self.missed_commands = 0

    def open(self, skills) -> None:
        self._start()
        from tmskills.hardware import session

        for skill in skills:  # every start in reach and within the limits: nothing moves
            try:
                session.plan(self.robot, skill)
            except UserError as exc:
                raise UserError(
                    f"skill of seed {skill.meta.get('seed')} ({skill.meta.get('pattern')}): {exc}"
                ) from None

    def _start(self) -> None:
        from tmskills.hardware.sim import Box, SimulatedFranka

        if self.args.sim:
            self.sim = SimulatedFranka(Box(friction=self.config.frictions[0]))
            try:
                self.sim.__enter__()
            except OSError as exc:
                self.sim = None
                if "available hostname" in str(exc):
                    raise UserError(
                        f"--sim: 127.0.0.1:{SIM_PORT} is taken (another franky-sim or "
                        f"libfranka server runs here): stop it or wait for it to end"
                    ) from None
                raise
        self.robot = _connect(self.args, self.sim, self.offset)

    def close(self) -> None:
        self.robot = None  # the connection goes before the simulator does
        if self.sim is not None:
            self.missed_commands += self.sim.missed_commands
            sim, self.sim = self.sim, None
            sim.__exit__(None, None, None)

    def run(self, skill):
        import franky

        from tmskills.budget import ScalarBudget
        from tmskills.control import ContactWatch, UficGains
        from tmskills.control.tank import TANK_MAX_J
        from tmskills.hardware import session
        from tmskills.hardware.force import ExternalWrenchEstimate
        from tmskills.hardware.franka import RunLimits

        energy = self.config.tank_energy_j
        for attempt in range(2):
            force = self.sim.force if self.sim else ExternalWrenchEstimate()
            pacer = self.sim if self.sim is not None and self.sim.lockstep else None
            try:
                return session.execute(
                    self.robot,
                    skill,
                    force,
                    ScalarBudget(energy, ContactWatch()),
                    session.plan(self.robot, skill),
                    speed_factor=self.args.speed_factor,
                    pacer=pacer,
                    limits=RunLimits(),
                    gains=UficGains(tank_max_j=max(TANK_MAX_J, energy)),
                )
            except (franky.Exception, RuntimeError) as exc:
                text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                if session.UDP_TIMEOUT not in text:
                    raise UserError(
                        f"the move to the start failed, the robot is stopped: "
                        f"{type(exc).__name__}: {text}; the runs before are kept "
                        f"(--resume)"
                    ) from None
                if attempt == 1:
                    raise UserError(
                        f"the move to the start timed out twice in libfranka ({text}): check "
                        f"the network link and --resume"
                    ) from None
                print(
                    f"tmskills franka collect: note: the move to the start timed out in libfranka "
                    f"({text}); connecting again",
                    file=sys.stderr,
                )
                self.close()
                self._start()
