"""Wipe an area of a surface as one continuous run: plan from the heat map, recover, re-plan."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from tmskills.errors import UserError
from tmskills.io import atomic_write, check_writable, exclusive_folder

HELP = "wipe an area: plan strokes from the energy heat map, run them continuously, recover from halts"
LOCK = ".wipe_area.lock"


def add_arguments(p: argparse.ArgumentParser) -> None:
    # A value that starts with a minus and a digit is a value, not a flag (this command has no
    # flag of that shape): --region "-0.05,-0.05;..." as well as --region=-0.05,...
    p._negative_number_matcher = re.compile(r"^-\.?\d")
    p.add_argument("--model", required=True, help="run folder (or model.pt) of the estimator")
    p.add_argument("--surface", default="curved", help="surface the robot wipes (default curved)")
    p.add_argument(
        "--plan-on",
        help="surface whose scan the plan is made on (default --surface; "
        "name the ordinary one, e.g. planar for planar_hole, to leave the defect unseen)",
    )
    p.add_argument(
        "--region",
        default="all",
        help="'all' (default) or a polygon 'u,v;u,v;u,v' in "
        "the scan's surface coordinates (m); a first coordinate may be negative",
    )
    p.add_argument("--energy-j", type=float, default=float("inf"), help="energy limit (J), default none")
    p.add_argument("--time-s", type=float, default=float("inf"), help="robot-time limit (s), default none")
    p.add_argument("--spacing", type=float, default=0.034, help="lane spacing (m), default 0.034")
    p.add_argument(
        "--orientation",
        choices=("auto", "u", "v"),
        default="auto",
        help="lane direction (default auto: the map's cheapest)",
    )
    p.add_argument("--no-recovery", action="store_true", help="the baseline: the first halt ends the job")
    p.add_argument(
        "--map",
        help="stroke heat map (.npz) to load, or to save after building it "
        "(a file that is not this surface's lane map for this model is refused); default "
        "OUT/lane_map_SURFACE.npz, rebuilt when it is another model's",
    )
    p.add_argument("--out", default="wipe_area", help="folder for summary.json, plot and video (default wipe_area)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", action="store_true", help="write OUT/area.png")
    p.add_argument(
        "--video",
        action="store_true",
        help="write OUT/area.mp4 (or .gif without an mp4 "
        "writer; every 10th period; rendering needs MUJOCO_GL=egl or osmesa headless)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    check_writable("--out", args.out, directory=True)
    out = Path(args.out)
    check_writable("--out", out / "summary.json")
    if args.map is not None:
        check_writable("--map", args.map)
        if Path(args.map).suffix.lower() != ".npz":
            raise UserError(f"--map {args.map}: a lane map is a .npz file; give a name ending in .npz")
    existed = out.exists()
    try:
        with exclusive_folder(out, LOCK, "tmskills wipe-area"):
            try:
                return _run_locked(args, out)
            except BaseException:
                (out / LOCK).unlink(missing_ok=True)  # still ours: no lock left behind
                raise
    except BaseException:
        if not existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # a refused job leaves no folder it made
        raise


def _run_locked(args: argparse.Namespace, out: Path) -> int:
    from tmskills.area import PlanSettings
    from tmskills.area.api import area_job
    from tmskills.area.plot import plot_job

    settings = PlanSettings(spacing_m=args.spacing, orientation=args.orientation)
    plan_on = args.plan_on or args.surface
    map_path = Path(args.map) if args.map else out / f"lane_map_{plan_on}.npz"
    map_is_new = not map_path.exists()
    made = None  # the first folder saving the map would create
    if not map_path.parent.exists():
        made = map_path.parent
        while not made.parent.exists():
            made = made.parent
    try:
        job = area_job(
            args.model,
            args.surface,
            plan_on=plan_on,
            region=args.region,
            energy_j=args.energy_j,
            time_s=args.time_s,
            recover=not args.no_recovery,
            map_path=map_path,
            map_is_cache=args.map is None,
            note=_say,
            settings=settings,
            video_every=10 if args.video else 0,
        )
        _check_startable(job, args)
    except BaseException:
        if map_is_new:  # a refused job leaves nothing behind, not even the map it built
            map_path.unlink(missing_ok=True)
            if made is not None:
                _remove_empty(map_path.parent, made)
        raise
    plan = job.plan
    for defect in job.scan.defects:
        (u0, u1), (v0, v1) = defect["u_m"], defect["v_m"]
        _say(
            f"the scan shows {defect['area_cm2']:.0f} cm^2 {_DEFECT[defect['kind']]} at u {u0:.3f}..{u1:.3f}, "
            f"v {v0:.3f}..{v1:.3f} m: planned around"
        )
    if plan.undone:
        _say(
            f"the limits leave {len(plan.undone)} strokes undone ({plan.undone_cm2:.0f} cm^2 of the "
            f"region) before the job starts"
        )
    try:
        summary = job.run(progress=not args.no_progress)
        code = 0
    except KeyboardInterrupt:  # what was done is kept: the summary says where it stopped
        job.ended_by = "interrupted"
        summary, code = job.summary(), 130
    except Exception as exc:  # not expected once running; still, what was done is kept first
        job.ended_by = f"error: {type(exc).__name__}: {exc}"
        _write_summary(job.summary(), args, plan_on, out)
        raise
    text = _write_summary(summary, args, plan_on, out)
    if args.plot:
        plot_job(job, out / "area.png", title=f"{args.surface} (planned on {plan_on})")
    if args.video and job.frames:
        from tmskills.morph.video import write_video

        reason = write_video(job.frames, out / "area.mp4", fps=10)
        if reason:  # no mp4 writer here: a GIF with Pillow
            reason = write_video(job.frames, out / "area.gif", fps=10)
        if reason:
            _say(f"no video: {reason}")
    if args.json:
        print(text)
    else:
        print(report_line(args.surface, summary, out))
    return code


def _remove_empty(folder: Path, top: Path) -> None:
    """Remove ``folder`` and its parents up to ``top`` (folders the job made) while they are empty."""
    if folder != top and top not in folder.parents:
        return
    while folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
        if folder == top:
            break
        folder = folder.parent


def _write_summary(summary: dict, args, plan_on: str, out: Path) -> str:
    summary.update({"surface": args.surface, "plan_on": plan_on, "region": args.region, "model": str(args.model)})
    text = json.dumps(summary, indent=2, default=_plain)
    atomic_write(out / "summary.json", lambda tmp: Path(tmp).write_text(text))
    return text


def _check_startable(job, args) -> None:
    """Refuse, before anything moves, a job that could do nothing or would fail on its way."""
    plan = job.plan
    if not plan.strokes:
        if plan.undone:
            first = plan.undone[0]
            raise UserError(
                f"the limits (--energy-j {args.energy_j:g} J, --time-s {args.time_s:g} s) pay for "
                f"none of the {len(plan.undone)} strokes (the first alone takes "
                f"{first.duration_s:.1f} s and ~{(1 + job.settings.margin) * first.predicted_j:.2f} J); "
                f"raise them"
            )
        raise UserError(
            "no stroke fits the region (the pad needs a 4 cm wide piece of surface); give a larger --region"
        )
    if args.video:
        try:
            job.env.render()
        except Exception as exc:  # no OpenGL: MuJoCo's FatalError, before the job, not after it
            raise UserError(
                f"--video: cannot render ({type(exc).__name__}: {exc}); headless, set MUJOCO_GL=egl or osmesa"
            ) from None


_DEFECT = {
    "unseen": "where it sees no surface",
    "below": "below the surface (a pocket, a hole's floor)",
    "above": "above the surface (a step)",
}


def report_line(surface: str, summary: dict, out) -> str:
    """The command's one line: the figures of ``summary`` (one account: wiped <= reachable)."""
    c, e, left = summary["coverage"], summary["energy"], summary["left"]
    parts = [
        (
            f"{surface}: wiped {100 * c['coverage_of_reachable']:.1f} % of the reachable region "
            f"({c['wiped_cm2']:.0f} of {c['reachable_cm2']:.0f} cm^2)"
        ),
        (
            f"{summary['halts']} halts, {summary['misses']} misses, {summary['recoveries']} recoveries, "
            f"{summary['hits']} hits"
        ),
        f"energy {e['used_j']:.2f} J (plan bound {e['plan_bound_j']:.2f} J)",
    ]
    why = [
        f"{v:.0f} cm^2 {k}"
        for k, v in (
            ("absent in the scan", left["absent_in_scan_cm2"]),
            ("kept out (marks, clearances, given up)", left["kept_out_cm2"]),
            ("undone by the limits", left["undone_by_limits_cm2"]),
        )
        if v >= 0.5
    ]
    if left["refused_strokes"]:
        why.append(
            f"{left['refused_strokes']} strokes refused by the executability check "
            f"(first: {summary['refusals'][0]['reason']})"
        )
    if why:
        parts.append("left: " + ", ".join(why))
    ended = summary["ended_by"]
    if summary.get("fault"):
        ended = f"{ended} ({summary['fault']})"
    parts.append(f"ended: {ended}; wrote {out}")
    return "; ".join(parts)


def _say(message: str) -> None:
    print(f"tmskills wipe-area: {message}", file=sys.stderr)


def _plain(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
