"""Plan wiping skills on a scan of a surface and write them as CSV files (or check CSV files)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tmskills.errors import UserError
from tmskills.io import check_writable
from tmskills.limits import FORCE_N, SEED_MAX, SPEED_M_S, WIPE_DURATION_S, check_int, check_range

HELP = "plan tactile wiping skills on a point-cloud scan and write them as CSV"
MAX_PLANNED = 10_000  # skills one call plans (and files it writes)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--surface", default="planar", help="planar, inclined or curved (default planar)")
    p.add_argument("--pattern", default="line", help="line, zigzag, spiral or random (default line)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first skill's pattern (default 0)")
    p.add_argument(
        "--count", type=int, default=1, help="number of skills, seeds seed..seed+count-1; needs --out DIR/ (default 1)"
    )
    p.add_argument("--force", type=float, default=5.0, help="desired normal force f_d in N (default 5)")
    p.add_argument("--speed", type=float, default=0.05, help="wiping speed in m/s (default 0.05)")
    p.add_argument(
        "--duration", type=float, default=5.0, help="wipe duration in s, after the 0.6 s approach (default 5)"
    )
    p.add_argument(
        "--scan-noise-mm", type=float, default=0.0, help="depth noise of the scan, standard deviation in mm (default 0)"
    )
    p.add_argument("--out", help="CSV file, or a directory (ending in /) for --count > 1")
    p.add_argument("--plot", help="write a PNG of the scan and the planned path(s)")
    p.add_argument(
        "--check", nargs="+", metavar="CSV", help="instead of planning, validate these skill files against --surface"
    )


def run(args: argparse.Namespace) -> int:
    if args.check:
        return _check(args)
    from tmskills.skills.csv_io import save_skill_csv
    from tmskills.skills.patterns import PATTERNS
    from tmskills.skills.planner import plan_on_surface

    if args.pattern not in PATTERNS:
        raise UserError(f"--pattern must be one of {', '.join(PATTERNS)}, got {args.pattern!r}")
    check_range("--force", args.force, *FORCE_N, unit="N")
    check_range("--speed", args.speed, *SPEED_M_S, low_open=True, unit="m/s")
    check_range("--duration", args.duration, *WIPE_DURATION_S, unit="s")
    check_int("--count", args.count, 1, MAX_PLANNED)
    check_int("--seed", args.seed, 0, SEED_MAX - args.count + 1)
    check_range("--scan-noise-mm", args.scan_noise_mm, 0.0, 10.0, unit="mm")
    if not args.out and not args.plot:
        raise UserError("nothing to write: give --out (a CSV file or DIR/) and/or --plot PNG")
    if args.plot:
        check_writable("--plot", args.plot)
    out_dir = _out_dir(args)
    skills = []
    for seed in range(args.seed, args.seed + args.count):
        skill = plan_on_surface(
            args.surface,
            args.pattern,
            seed,
            args.force,
            args.speed,
            args.duration,
            scan_noise_m=args.scan_noise_mm / 1000,
        )
        skills.append(skill)
        if args.out:
            target = out_dir / f"{args.surface}_{args.pattern}_{seed:04d}.csv" if out_dir else Path(args.out)
            save_skill_csv(skill, target)
            print(
                f"{target}: {len(skill)} samples, {skill.duration_s:.2f} s, "
                f"{skill.meta['length_m']:.3f} m of {args.pattern} on {args.surface}"
            )
    if args.plot:
        from tmskills.skills.plot import plot_plan
        from tmskills.skills.scan import scan_surface

        cloud = scan_surface(args.surface, noise_m=args.scan_noise_mm / 1000, seed=args.seed)
        title = f"{args.pattern} on {args.surface}, seeds {args.seed}..{args.seed + args.count - 1}"
        print(f"plot: {plot_plan(cloud, skills, args.plot, title)}")
    return 0


def _out_dir(args: argparse.Namespace) -> Path | None:
    """The directory to write into, or None when --out names one file."""
    if not args.out:
        return None
    out = Path(args.out)
    if args.out.endswith(("/", "\\")) or out.is_dir():
        out.mkdir(parents=True, exist_ok=True)
        return out
    if args.count > 1:
        raise UserError(
            f"--count {args.count} writes several files: --out must be a directory (end it with /), got {args.out}"
        )
    return None


def _check(args: argparse.Namespace) -> int:
    from tmskills.skills.csv_io import load_skill_csv

    for name in args.check:
        skill = load_skill_csv(name, surface=args.surface)
        print(f"{name}: ok, {len(skill)} samples, {skill.duration_s:.2f} s, f_d {skill.force_n:g} N, on {args.surface}")
    return 0
