"""The paper's safety experiments: force tracking and contact loss for four energy budgets."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tmskills.errors import UserError
from tmskills.limits import WIPE_DURATION_S, check_int, check_range

HELP = "compare energy budgets (low, high, expert, learned) on force tracking and contact loss"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="training run folder (with model.pt) or a model.pt")
    p.add_argument("--seeds", type=int, default=3, help="wipes per experiment (default 3)")
    p.add_argument("--friction", type=float, default=0.4, help="Coulomb friction mu (default 0.4)")
    p.add_argument("--duration", type=float, default=5.0, help="tracking wipe length in s (default 5)")
    p.add_argument("--margin", type=float, default=0.10, help="schedule margin (default 0.10 = +10 %%)")
    p.add_argument("--lookahead", type=int, default=1, help="schedule lookahead in steps (default 1)")
    p.add_argument("--refill-factor", type=float, default=None,
                   help="refill at most this times the predicted step energy (default: the schedule's)")
    p.add_argument("--refill-floor", type=float, default=None,
                   help="refill allowance in J a step on top of the factor (default: the schedule's)")
    p.add_argument("--refill-cap", type=float, default=None, help="refill at most this many J a step")
    p.add_argument("--refill-after-contact-loss", action="store_true",
                   help="ablation: let refill on demand go on after contact is lost")
    p.add_argument("--out", help="folder for the plots (default RUN/safety)")
    p.add_argument("--video", help="write a video of the contact-loss case (high vs learned)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from tmskills.cell.surfaces import get_surface
    from tmskills.learn.estimator import EnergyEstimator
    from tmskills.morph import experiments as ex
    from tmskills.morph.figures import plot_experiment, plot_fall
    from tmskills.morph.report import markdown_tables, schedule_settings

    check_int("--seeds", args.seeds, 1)
    check_range("--friction", args.friction, 0.0, 2.0, low_open=True)
    check_range("--duration", args.duration, *WIPE_DURATION_S, unit="s")
    check_range("--margin", args.margin, 0.0)
    check_int("--lookahead", args.lookahead, 1)
    for flag in ("refill_factor", "refill_floor", "refill_cap"):
        if getattr(args, flag) is not None:
            check_range("--" + flag.replace("_", "-"), getattr(args, flag), 0.0)
    model_path = Path(args.model)
    if model_path.is_dir():
        model_path = model_path / "model.pt"
    if not model_path.is_file():
        raise UserError(f"no trained model at {model_path} (run `tmskills train` first)")
    out = Path(args.out) if args.out else model_path.parent / "safety"
    estimator = EnergyEstimator.load(model_path)
    options = {"margin": args.margin, "lookahead_steps": args.lookahead}
    if args.refill_factor is not None:
        options["refill_factor"] = args.refill_factor
    if args.refill_floor is not None:
        options["refill_floor_j"] = args.refill_floor
    if args.refill_cap is not None:
        options["refill_cap_j"] = args.refill_cap
    if args.refill_after_contact_loss:
        options["refill_in_contact_only"] = False
    seeds = tuple(range(args.seeds))

    _log(f"tracking on {ex.TRACKING_SURFACE}, {args.seeds} seed(s) ...")
    tracking = ex.run_tracking(estimator.predict_power, seeds, friction=args.friction,
                               duration_s=args.duration, schedule_options=options)
    _log(f"contact loss on {ex.LOSS_EXECUTED_ON}, {args.seeds} seed(s) ...")
    loss = ex.run_contact_loss(estimator.predict_power, seeds, friction=args.friction,
                               schedule_options=options)
    dropoff = get_surface(ex.LOSS_EXECUTED_ON)
    plots = [plot_experiment(tracking, out / "tracking.png",
                             f"tracking, {ex.TRACKING_SURFACE}, f_d = {ex.FORCE_N:g} N, seed 0"),
             plot_experiment(loss, out / "contact_loss.png",
                             f"contact loss, {ex.LOSS_EXECUTED_ON}, f_d = {ex.FORCE_N:g} N, seed 0"),
             plot_fall(loss, out / "contact_loss_fall.png", dropoff.center_m[2], dropoff.board_drop_m,
                       "contact loss: pad height and touch force at 1 kHz, seed 0")]
    result = {"tracking": tracking.summary, "contact_loss": loss.summary, "paper": ex.PAPER,
              "config": {"model": str(model_path), "seeds": args.seeds, "friction": args.friction,
                         "tracking_duration_s": args.duration, "schedule": schedule_settings(options),
                         "peak_force": "max of the pad's touch sensor over 1 kHz ticks on the board"},
              "plots": [str(p) for p in plots]}
    if args.video:
        result["video"] = _video(args, estimator, options)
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
    by_name = {b.name: b for b in ex.budgets(skill, args.friction, estimator.predict_power, options)}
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
