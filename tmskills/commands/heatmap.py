"""Draw the energy heat map of a surface: predicted budgets of skills started from a grid."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from tmskills.io import check_writable
from tmskills.limits import FORCE_N, SEED_MAX, SPEED_M_S, WIPE_DURATION_S, check_int, check_range

HELP = "energy heat map: predicted energy of skills started across a scanned surface (PNG + .npz)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="run folder (or model.pt) of the estimator")
    p.add_argument("--surface", default="curved", help="surface to map (default curved)")
    p.add_argument(
        "--out", default="heatmap.png", help="picture (default heatmap.png); the map itself is saved beside it as .npz"
    )
    p.add_argument(
        "--pattern",
        default="random",
        choices=("line", "zigzag", "spiral", "random"),
        help="motion pattern of the skills (default random)",
    )
    p.add_argument(
        "--grid",
        type=int,
        nargs=2,
        default=[10, 10],
        metavar=("NU", "NV"),
        help="start points along u and v (default 10 10)",
    )
    p.add_argument("--skills-per-point", type=int, default=2, help="skills averaged per point")
    p.add_argument("--force", type=float, default=5.0, dest="force_n", help="f_d (N), default 5")
    p.add_argument("--speed", type=float, default=0.05, dest="speed_m_s", help="m/s, default 0.05")
    p.add_argument(
        "--duration", type=float, default=3.0, dest="duration_s", help="wipe duration (s) after the approach, default 3"
    )
    p.add_argument("--friction", type=float, default=0.4, help="mu for a friction-input model")
    p.add_argument("--seed", type=int, default=0, help="seed of the skill shapes")
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="where the skills are planned: local processes (default) or Ray tasks",
    )
    p.add_argument(
        "--workers", type=int, default=0, help="planning processes or Ray tasks at once (default 0: every core / CPU)"
    )
    p.add_argument("--address", help="with --backend ray: join this running cluster (auto or HOST:PORT)")


def run(args: argparse.Namespace) -> int:
    from tmskills.data.backends import make_backend
    from tmskills.learn.evaluate import load_estimator
    from tmskills.learn.heatmap import EnergyMap, plot_heatmap

    for n in args.grid:
        check_int("--grid", n, 2, 200)
    check_int("--skills-per-point", args.skills_per_point, 1, 100)
    check_range("--force", args.force_n, *FORCE_N, unit="N")
    check_range("--speed", args.speed_m_s, *SPEED_M_S, low_open=True, unit="m/s")
    check_range("--duration", args.duration_s, *WIPE_DURATION_S, unit="s")
    check_range("--friction", args.friction, 0.0, 2.0, low_open=True)
    check_writable("--out", args.out)
    check_int("--workers", args.workers, 0, 100_000)
    check_int("--seed", args.seed, 0, SEED_MAX)
    estimator = load_estimator(args.model)
    backend = make_backend(
        args.backend, args.workers, args.address, lambda message: print(f"tmskills heatmap: {message}", file=sys.stderr)
    )
    try:
        energy_map = EnergyMap.build(
            estimator,
            args.surface,
            args.pattern,
            tuple(args.grid),
            force_n=args.force_n,
            speed_m_s=args.speed_m_s,
            duration_s=args.duration_s,
            skills_per_point=args.skills_per_point,
            friction=args.friction,
            seed=args.seed,
            backend=backend,
        )
    finally:
        backend.close()
    out = Path(args.out)
    plot_heatmap(energy_map, out, args.pattern)
    energy_map.save(out.with_suffix(".npz"))
    e = energy_map.energy_j[args.pattern]
    print(
        f"{args.surface}, {args.pattern}: energy {float(np.nanmin(e)):.3f} ... {float(np.nanmax(e)):.3f} J "
        f"over {e.size} start points; wrote {out} and {out.with_suffix('.npz')}"
    )
    return 0
