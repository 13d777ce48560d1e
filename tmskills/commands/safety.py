"""The safety experiments: force tracking, contact loss (six harder cases), ordinary wipes,
the calibrated margin's coverage and the contact watch under noise and latency."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tmskills.io import atomic_write_json
from tmskills.limits import MARGIN_MAX, WIPE_DURATION_S, check_int, check_range

HELP = (
    "compare energy budgets (low, high, expert, learned with and without the contact watch) on "
    "force tracking, contact loss and ordinary wipes"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="training run folder (with model.pt) or a model.pt")
    p.add_argument(
        "--data",
        help="dataset folder: its curved test split gives the ordinary wipes and "
        "the calibrated margin's coverage (without: planned wipes, no coverage)",
    )
    p.add_argument("--seeds", type=int, default=3, help="wipes per tracking / contact-loss experiment (default 3)")
    p.add_argument("--ordinary", type=int, default=40, help="ordinary wipes for false alarms (default 40; 0: none)")
    p.add_argument(
        "--ordinary-surface",
        default="curved",
        choices=("curved", "planar", "inclined"),
        help="surface of the ordinary wipes (default curved: its test split; planar and "
        "inclined: their zero-shot split)",
    )
    p.add_argument("--friction", type=float, default=0.4, help="Coulomb friction mu (default 0.4)")
    p.add_argument("--duration", type=float, default=5.0, help="tracking wipe length in s (default 5)")
    p.add_argument(
        "--margin",
        default="auto",
        help="schedule margin: 'auto' (the calibration stored by `tmskills calibrate`, the "
        "default) or a number (0.1 = +10 %%)",
    )
    p.add_argument("--lookahead", type=int, default=1, help="schedule lookahead in steps (default 1)")
    p.add_argument(
        "--refill-factor",
        type=float,
        default=None,
        help="refill at most this times the predicted step energy (default: the schedule's)",
    )
    p.add_argument(
        "--refill-floor",
        type=float,
        default=None,
        help="refill allowance in J a step on top of the factor (default: the schedule's)",
    )
    p.add_argument("--refill-cap", type=float, default=None, help="refill at most this many J a step")
    p.add_argument(
        "--refill-after-contact-loss",
        action="store_true",
        help="ablation: let refill on demand go on after contact is lost",
    )
    p.add_argument(
        "--watch-force",
        type=float,
        default=None,
        help="contact watch: force threshold as a fraction of f_d (default 0.3)",
    )
    p.add_argument(
        "--watch-speed", type=float, default=None, help="contact watch: speed into the surface, m/s (default 0.005)"
    )
    p.add_argument("--watch-ticks", type=int, default=None, help="contact watch: consecutive 1 kHz ticks (default 3)")
    p.add_argument(
        "--scenarios", nargs="+", default=None, metavar="NAME", help="contact-loss scenarios to run (default: all)"
    )
    p.add_argument(
        "--noise",
        type=float,
        nargs="*",
        default=None,
        metavar="N",
        help="F/T noise levels (std, N) for the watch's robustness (default 0.5 1 2; none: skip)",
    )
    p.add_argument(
        "--latency",
        type=int,
        nargs="*",
        default=None,
        metavar="MS",
        help="watch latencies in ms for its robustness (default 10 20 50 100; none: skip)",
    )
    p.add_argument("--out", help="folder for the plots and results.json (default RUN/safety)")
    p.add_argument("--video", help="write a video of the contact-loss case (high vs learned)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from tmskills.control import ContactWatch
    from tmskills.learn.checkpoint import model_file
    from tmskills.morph import experiments as ex
    from tmskills.morph import suite
    from tmskills.morph.report import markdown_tables

    check_int("--seeds", args.seeds, 1, 100)
    check_int("--ordinary", args.ordinary, 0, 10_000)
    check_range("--friction", args.friction, 0.0, 2.0, low_open=True)
    check_range("--duration", args.duration, *WIPE_DURATION_S, unit="s")
    check_int("--lookahead", args.lookahead, 1)
    for flag in ("refill_factor", "refill_floor", "refill_cap"):
        if getattr(args, flag) is not None:
            check_range("--" + flag.replace("_", "-"), getattr(args, flag), 0.0)
    noise = tuple(suite.NOISE_N if args.noise is None else args.noise)
    latency = tuple(suite.LATENCY_MS if args.latency is None else args.latency)
    for sigma in noise:
        check_range("--noise", sigma, 0.0, 50.0, unit="N")
    for ms in latency:
        check_int("--latency", ms, 0, 1000)
    watch: dict[str, Any] = {}  # ContactWatch's keywords (floats and the int ticks)
    if args.watch_force is not None:
        watch["force_fraction"] = check_range(
            "--watch-force", args.watch_force, 0.0, 0.8, low_open=True, high_open=True
        )
    if args.watch_speed is not None:
        watch["speed_m_s"] = check_range("--watch-speed", args.watch_speed, 0.0, 1.0, unit="m/s")
    if args.watch_ticks is not None:
        watch["ticks"] = check_int("--watch-ticks", args.watch_ticks, 1, 1000)
    auto_margin = str(args.margin).strip().lower() == "auto"
    config = suite.SafetyConfig(
        data=args.data,
        seeds=args.seeds,
        ordinary=args.ordinary,
        ordinary_surface=args.ordinary_surface,
        friction=args.friction,
        duration_s=args.duration,
        margin=None if auto_margin else check_range("--margin", args.margin, 0.0, MARGIN_MAX),
        lookahead_steps=args.lookahead,
        refill_factor=args.refill_factor,
        refill_floor_j=args.refill_floor,
        refill_cap_j=args.refill_cap,
        refill_in_contact_only=not args.refill_after_contact_loss,
        watch=ContactWatch(**watch),
        scenarios=tuple(args.scenarios or ex.SCENARIOS),
        noise_n=noise,
        latency_ms=latency,
        video=args.video,
    )

    model = model_file(args.model)
    out = Path(args.out) if args.out else model.parent / "safety"
    result = suite.run_safety(model, config, out=out, log=_log)
    atomic_write_json(out / "results.json", result)
    print(json.dumps(result) if args.json else markdown_tables(result))
    return 0


def _log(message: str) -> None:
    print(f"tmskills safety: {message}", file=sys.stderr, flush=True)
