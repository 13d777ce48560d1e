"""The safety experiments: force tracking, contact loss (six harder cases), ordinary wipes,
the calibrated margin's coverage and the contact watch under noise and latency."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tmskills.errors import UserError
from tmskills.io import atomic_write_json
from tmskills.limits import WIPE_DURATION_S, check_int, check_range

HELP = ("compare energy budgets (low, high, expert, learned with and without the contact watch) on "
        "force tracking, contact loss and ordinary wipes")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="training run folder (with model.pt) or a model.pt")
    p.add_argument("--data", help="dataset folder: its curved test split gives the ordinary wipes and "
                                   "the calibrated margin's coverage (without: planned wipes, no coverage)")
    p.add_argument("--seeds", type=int, default=3, help="wipes per tracking / contact-loss experiment (default 3)")
    p.add_argument("--ordinary", type=int, default=40, help="ordinary wipes for false alarms (default 40; 0: none)")
    p.add_argument("--ordinary-surface", default="curved", choices=("curved", "planar", "inclined"),
                   help="surface of the ordinary wipes (default curved: its test split; planar and "
                        "inclined: their zero-shot split)")
    p.add_argument("--friction", type=float, default=0.4, help="Coulomb friction mu (default 0.4)")
    p.add_argument("--duration", type=float, default=5.0, help="tracking wipe length in s (default 5)")
    p.add_argument("--margin", default="auto",
                   help="schedule margin: 'auto' (the calibration stored by `tmskills calibrate`, the "
                        "default) or a number (0.1 = +10 %%)")
    p.add_argument("--lookahead", type=int, default=1, help="schedule lookahead in steps (default 1)")
    p.add_argument("--refill-factor", type=float, default=None,
                   help="refill at most this times the predicted step energy (default: the schedule's)")
    p.add_argument("--refill-floor", type=float, default=None,
                   help="refill allowance in J a step on top of the factor (default: the schedule's)")
    p.add_argument("--refill-cap", type=float, default=None, help="refill at most this many J a step")
    p.add_argument("--refill-after-contact-loss", action="store_true",
                   help="ablation: let refill on demand go on after contact is lost")
    p.add_argument("--watch-force", type=float, default=None,
                   help="contact watch: force threshold as a fraction of f_d (default 0.3)")
    p.add_argument("--watch-speed", type=float, default=None,
                   help="contact watch: speed into the surface, m/s (default 0.005)")
    p.add_argument("--watch-ticks", type=int, default=None,
                   help="contact watch: consecutive 1 kHz ticks (default 3)")
    p.add_argument("--scenarios", nargs="+", default=None, metavar="NAME",
                   help="contact-loss scenarios to run (default: all)")
    p.add_argument("--noise", type=float, nargs="*", default=None, metavar="N",
                   help="F/T noise levels (std, N) for the watch's robustness (default 0.5 1 2; none: skip)")
    p.add_argument("--latency", type=int, nargs="*", default=None, metavar="MS",
                   help="watch latencies in ms for its robustness (default 10 20 50 100; none: skip)")
    p.add_argument("--out", help="folder for the plots and results.json (default RUN/safety)")
    p.add_argument("--video", help="write a video of the contact-loss case (high vs learned)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from tmskills.control import ContactWatch
    from tmskills.learn.estimator import EnergyEstimator
    from tmskills.morph import calibration as cal
    from tmskills.morph import experiments as ex
    from tmskills.morph import suite
    from tmskills.morph.report import markdown_tables, schedule_settings

    started = time.perf_counter()
    check_int("--seeds", args.seeds, 1)
    check_int("--ordinary", args.ordinary, 0)
    check_range("--friction", args.friction, 0.0, 2.0, low_open=True)
    check_range("--duration", args.duration, *WIPE_DURATION_S, unit="s")
    check_int("--lookahead", args.lookahead, 1)
    for flag in ("refill_factor", "refill_floor", "refill_cap"):
        if getattr(args, flag) is not None:
            check_range("--" + flag.replace("_", "-"), getattr(args, flag), 0.0)
    scenarios = tuple(args.scenarios or ex.SCENARIOS)
    unknown = sorted(set(scenarios) - set(ex.SCENARIOS))
    if unknown:
        raise UserError(f"unknown scenarios {unknown}; known: {list(ex.SCENARIOS)}")
    noise = tuple(suite.NOISE_N if args.noise is None else args.noise)
    latency = tuple(suite.LATENCY_MS if args.latency is None else args.latency)
    for sigma in noise:
        check_range("--noise", sigma, 0.0, 50.0, unit="N")
    for ms in latency:
        check_int("--latency", ms, 0, 1000)
    watch_options = {}
    if args.watch_force is not None:
        watch_options["force_fraction"] = check_range("--watch-force", args.watch_force, 0.0, 0.8,
                                                      low_open=True, high_open=True)
    if args.watch_speed is not None:
        watch_options["speed_m_s"] = check_range("--watch-speed", args.watch_speed, 0.0, 1.0, unit="m/s")
    if args.watch_ticks is not None:
        watch_options["ticks"] = check_int("--watch-ticks", args.watch_ticks, 1, 1000)

    auto_margin = str(args.margin).strip().lower() == "auto"
    fixed_margin = None if auto_margin else check_range("--margin", args.margin, 0.0)

    model_path = Path(args.model)
    if model_path.is_dir():
        model_path = model_path / "model.pt"
    if not model_path.is_file():
        raise UserError(f"no trained model at {model_path} (run `tmskills train` first)")
    out = Path(args.out) if args.out else model_path.parent / "safety"
    estimator = EnergyEstimator.load(model_path)
    calibration = None
    if auto_margin:
        calibration = cal.require_calibration(model_path)
        margin = calibration.margin
    else:
        margin = fixed_margin
        try:  # for the coverage report, if there is a valid one
            calibration = cal.load_calibration(model_path)
        except UserError:
            calibration = None
    options = {"margin": margin, "lookahead_steps": args.lookahead,
               "contact_watch": ContactWatch(**watch_options)}
    if args.refill_factor is not None:
        options["refill_factor"] = args.refill_factor
    if args.refill_floor is not None:
        options["refill_floor_j"] = args.refill_floor
    if args.refill_cap is not None:
        options["refill_cap_j"] = args.refill_cap
    if args.refill_after_contact_loss:
        options["refill_in_contact_only"] = False
    seeds = tuple(range(args.seeds))

    ordinary, source, coverage = [], "", None
    if args.ordinary:
        surface = args.ordinary_surface
        ordinary = ex.ordinary_skills(args.ordinary, args.data, args.friction, surface)
        split = "test" if surface == ex.TRACKING_SURFACE else "zero-shot"
        source = (f"{args.ordinary} {surface} {split}-split skills of {args.data} (patterns in turn), "
                  f"mu = {args.friction:g}" if args.data else
                  f"{args.ordinary} planned {surface} wipes (no --data)")
    if args.data and calibration is not None:
        from tmskills.data import load_dataset
        coverage = cal.coverage(estimator, load_dataset(args.data, splits=("test",)), calibration)

    result = suite.run_suite(estimator.predict_power, seeds=seeds, friction=args.friction,
                             duration_s=args.duration, schedule_options=options, ordinary=ordinary,
                             ordinary_source=source, ordinary_surface=args.ordinary_surface,
                             coverage=coverage,
                             calibration=calibration if coverage is not None else None,
                             scenarios=scenarios, noise_n=noise, latency_ms=latency, out=out, log=_log)
    result["paper"] = ex.PAPER
    result["config"] = {"model": str(model_path), "data": args.data, "seeds": args.seeds,
                        "friction": args.friction, "tracking_duration_s": args.duration,
                        "margin": "auto" if auto_margin else margin,
                        "schedule": schedule_settings(options),
                        "peak_force": "max of the pad's touch sensor over the 1 kHz ticks in which the pad "
                                      "touched anything more than 1 cm below the wiped plane"}
    if args.video:
        result["video"] = _video(args, estimator, options)
    result["wall_s"] = time.perf_counter() - started
    atomic_write_json(out / "results.json", result)
    if args.json:
        print(json.dumps(result))
    else:
        print(markdown_tables(result))
    return 0


def _video(args, estimator, options) -> str | None:
    from tmskills.envs.wiping import WipingEnv
    from tmskills.morph import experiments as ex
    from tmskills.morph.video import render_rollout, side_by_side, write_video

    skill = ex.contact_loss_skill(0)
    by_name = ex.budgets(skill, args.friction, estimator.predict_power, options)
    try:
        env = WipingEnv(ex.LOSS_EXECUTED_ON, args.friction, render_mode="rgb_array")
        clips = [render_rollout(env, skill, by_name[n]) for n in ("high", "learned")]
        env.close()
    except Exception as exc:  # no OpenGL context: set MUJOCO_GL=egl before starting
        _log(f"video skipped: rendering failed ({exc})")
        return None
    reason = write_video(side_by_side(*clips), args.video)
    if reason:
        _log(f"video skipped: {reason}")
        return None
    _log(f"wrote {args.video} (left: high 200 J, right: learned schedule)")
    return str(args.video)


def _log(message: str) -> None:
    print(f"tmskills safety: {message}", file=sys.stderr, flush=True)
