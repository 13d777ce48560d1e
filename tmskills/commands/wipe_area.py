"""Wipe an area of a surface as one continuous run: plan from the heat map, recover, re-plan."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from tmskills.io import atomic_write, check_writable

HELP = "wipe an area: plan strokes from the energy heat map, run them continuously, recover from halts"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="run folder (or model.pt) of the estimator")
    p.add_argument("--surface", default="curved", help="surface the robot wipes (default curved)")
    p.add_argument("--plan-on", help="surface whose scan the plan is made on (default --surface; "
                   "name the ordinary one, e.g. planar for planar_hole, to leave the defect unseen)")
    p.add_argument("--region", default="all", help="'all' (default) or a polygon 'u,v;u,v;u,v' in "
                   "the scan's surface coordinates (m)")
    p.add_argument("--energy-j", type=float, default=float("inf"), help="energy limit (J), default none")
    p.add_argument("--time-s", type=float, default=float("inf"), help="robot-time limit (s), default none")
    p.add_argument("--spacing", type=float, default=0.034, help="lane spacing (m), default 0.034")
    p.add_argument("--orientation", choices=("auto", "u", "v"), default="auto",
                   help="lane direction (default auto: the map's cheapest)")
    p.add_argument("--no-recovery", action="store_true", help="the baseline: the first halt ends the job")
    p.add_argument("--map", help="stroke heat map (.npz) to load, or to save after building it")
    p.add_argument("--out", default="wipe_area", help="folder for summary.json, plot and video "
                   "(default wipe_area)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", action="store_true", help="write OUT/area.png")
    p.add_argument("--video", action="store_true", help="write OUT/area.mp4 (or .gif without an mp4 "
                   "writer; every 10th period; rendering needs MUJOCO_GL=egl or osmesa headless)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from tmskills.area import PlanSettings
    from tmskills.area.api import area_job
    from tmskills.area.plot import plot_job

    out = Path(args.out)
    check_writable("--out", out / "summary.json")
    settings = PlanSettings(spacing_m=args.spacing, orientation=args.orientation)
    job = area_job(args.model, args.surface, plan_on=args.plan_on, region=args.region,
                   energy_j=args.energy_j, time_s=args.time_s, recover=not args.no_recovery,
                   map_path=args.map or out / f"lane_map_{args.plan_on or args.surface}.npz",
                   settings=settings, video_every=10 if args.video else 0)
    plan = job.plan
    if plan.undone:
        print(f"tmskills wipe-area: the limits leave {len(plan.undone)} strokes undone "
              f"({plan.undone_cm2:.0f} cm^2 of the region) before the job starts")
    summary = job.run(progress=not args.no_progress)
    summary.update({"surface": args.surface, "plan_on": args.plan_on or args.surface,
                    "region": args.region, "model": str(args.model)})
    text = json.dumps(summary, indent=2, default=_plain)
    atomic_write(out / "summary.json", lambda tmp: Path(tmp).write_text(text))
    if args.plot:
        plot_job(job, out / "area.png", title=f"{args.surface} (planned on {args.plan_on or args.surface})")
    if args.video and job.frames:
        from tmskills.morph.video import write_video
        reason = write_video(job.frames, out / "area.mp4", fps=10)
        if reason:   # no mp4 writer here: a GIF with Pillow
            reason = write_video(job.frames, out / "area.gif", fps=10)
        if reason:
            print(f"tmskills wipe-area: no video: {reason}")
    if args.json:
        print(text)
    else:
        c, e = summary["coverage"], summary["energy"]
        print(f"{args.surface}: wiped {100 * c['coverage_of_reachable']:.1f} % of the reachable region "
              f"({c['wiped_cm2']:.0f} of {c['reachable_cm2']:.0f} cm^2), {summary['halts']} halts, "
              f"{summary['misses']} misses, {summary['recoveries']} recoveries, {summary['hits']} hits; "
              f"energy {e['used_j']:.2f} J (plan bound {e['plan_bound_j']:.2f} J), ended: {summary['ended_by']}; "
              f"wrote {out}")
    return 0


def _plain(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
