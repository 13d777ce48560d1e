"""Draw one example plan per wiping pattern into docs/img/plan_<pattern>.png.

Each picture is the curved surface's scan with three skills of one pattern (seeds 0-2),
6 s of wiping at 0.05 m/s, exactly as ``tmskills plan`` would plan them (much longer
straight lines would only fit along the patch's diagonal).

    .venv/bin/python scripts/plot_patterns.py [--surface curved] [--out docs/img]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tmskills.skills.patterns import PATTERNS
from tmskills.skills.planner import plan_on_surface
from tmskills.skills.plot import plot_plan
from tmskills.skills.scan import scan_surface


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--surface", default="curved")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "img"))
    parser.add_argument("--duration", type=float, default=6.0, help="wipe duration in s")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cloud = scan_surface(args.surface)
    for pattern in PATTERNS:
        skills = [plan_on_surface(args.surface, pattern, seed, duration_s=args.duration) for seed in range(3)]
        path = plot_plan(
            cloud,
            skills,
            out / f"plan_{pattern}.png",
            f"{pattern}: 3 skills (seeds 0-2) on the {args.surface} scan, {args.duration:g} s at 0.05 m/s",
        )
        print(f"{path}: {path.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
