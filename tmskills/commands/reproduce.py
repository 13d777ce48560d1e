"""Regenerate every published figure in dependency order, skipping the stages whose inputs are unchanged."""

from __future__ import annotations

import argparse
from pathlib import Path

from tmskills.errors import UserError

HELP = (
    "regenerate every published figure (collect, train, baselines, evaluate, calibrate, safety, "
    "area, RL, benchmark, pictures, docs tables), skipping stages whose inputs are unchanged; "
    "resumable; report in runs/.reproduce/report.md"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--list", action="store_true", help="list the stages, each fresh, stale or missing and why; run nothing"
    )
    p.add_argument("--dry-run", action="store_true", help="say what would run, reuse and adopt; run and write nothing")
    p.add_argument("--only", nargs="+", metavar="STAGE", help="run only these stages (others are reused where fresh)")
    p.add_argument("--until", metavar="STAGE", help="run the stages up to and including STAGE")
    p.add_argument(
        "--skip", nargs="+", default=[], metavar="STAGE", help="do not run these (listed as missing in the report)"
    )
    p.add_argument(
        "--adopt",
        nargs="+",
        default=[],
        metavar="STAGE",
        help="keep these stages' existing outputs as made by the current inputs (made outside "
        "tmskills reproduce), instead of remaking them",
    )
    p.add_argument("--root", default=".", help="the checkout to run in (default: the current folder)")


def run(args: argparse.Namespace) -> int:
    from tmskills import reproduce
    from tmskills.reproduce_stages import STAGES

    root = Path(args.root)
    if not (root / "tmskills").is_dir() or not (root / "configs").is_dir():
        raise UserError(
            f"--root {args.root}: not a tmskills checkout (no tmskills/ and configs/ there); run it from one"
        )
    if args.list:
        if args.only or args.until or args.skip or args.adopt or args.dry_run:
            raise UserError("--list runs nothing: give it alone")
        reproduce.select(STAGES)
        print(reproduce.list_stages(STAGES, root))
        return 0
    status, _ = reproduce.run(
        STAGES, root, only=args.only, until=args.until, skip=args.skip, adopt=args.adopt, dry_run=args.dry_run
    )
    return status
