"""Collect power labels: plan skills on scanned surfaces, execute them, record the tank's power."""

from __future__ import annotations

import argparse
from importlib.resources import files

from tmskills.errors import UserError

HELP = "collect a power-label dataset (Parquet shards + manifest), resumable"
DEFAULT_CONFIG = files("tmskills.configs") / "collect.toml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="TOML config (default configs/collect.toml)")
    p.add_argument("--quick", action="store_true", help="= --preset quick: a few skills of every kind")
    p.add_argument("--preset", help="a preset of the config (quick, demo)")
    p.add_argument("--out", help="dataset folder")
    p.add_argument("--resume", action="store_true", help="continue an interrupted collection")
    p.add_argument(
        "--workers",
        type=int,
        help="shards run at once (default 0: one per core of this machine, or every CPU of the Ray cluster)",
    )
    p.add_argument(
        "--backend", choices=("local", "ray"), help="where shards run: local worker processes (default) or Ray tasks"
    )
    p.add_argument(
        "--address",
        help="with --backend ray: join this running cluster (auto or "
        "HOST:PORT; default: RAY_ADDRESS, else start a local Ray instance)",
    )
    p.add_argument("--seed", type=int, help="base seed")
    p.add_argument("--shard-size", type=int, help="skills per shard")
    p.add_argument("--skills-per-pattern", type=int, help="skills of each pattern on every surface")
    p.add_argument("--surfaces", nargs="+", help="only these surfaces of the config")
    p.add_argument("--patterns", nargs="+", help="motion patterns (line zigzag spiral random)")
    p.add_argument("--frictions", nargs="+", type=float, help="friction coefficients, main one first")
    p.add_argument(
        "--force",
        type=float,
        nargs="+",
        dest="force_n",
        help="desired normal force f_d (N): a value or a LOW HIGH range",
    )
    p.add_argument(
        "--speed", type=float, nargs="+", dest="speed_m_s", help="wiping speed (m/s): a value or a LOW HIGH range"
    )
    p.add_argument(
        "--duration", type=float, nargs="+", dest="duration_s", help="wipe duration (s): a value or a LOW HIGH range"
    )
    p.add_argument("--tank-energy", type=float, dest="tank_energy_j", help="initial tank energy (J)")
    p.add_argument("--min-contact-ratio", type=float, help="reject rollouts below this contact ratio")


def run(args: argparse.Namespace) -> int:
    from tmskills.data import collect, load_config

    config = load_config(
        args.config,
        preset="quick" if args.quick else args.preset,
        out=args.out,
        workers=args.workers,
        backend=args.backend,
        seed=args.seed,
        shard_size=args.shard_size,
        skills_per_pattern=args.skills_per_pattern,
        surfaces=args.surfaces,
        patterns=tuple(args.patterns) if args.patterns else None,
        frictions=tuple(args.frictions) if args.frictions else None,
        force_n=_range(args.force_n),
        speed_m_s=_range(args.speed_m_s),
        duration_s=_range(args.duration_s),
        tank_energy_j=args.tank_energy_j,
        min_contact_ratio=args.min_contact_ratio,
    )
    if args.address and config.backend != "ray":
        raise UserError("--address needs --backend ray")
    m = collect(config, resume=args.resume, address=args.address)
    for name, why in m["recollected"].items():
        print(f"  collected again: {name} ({why})")
    rejected = m["skills_rejected"]
    print(
        f"skills kept {m['skills_kept']}, rejected {len(rejected)} of {m['skills_planned']}; "
        f"ran {m['skills_run']} in {m['wall_seconds']:.0f} s = {m['skills_per_s']:.2f} skills/s "
        f"({m['workers']}; {m['start_seconds']:.0f} s to start)"
    )
    print(f"splits: {m['splits']}; simulated contact: {m['contact_hours']:.3f} h")
    for sid, why in list(rejected.items())[:10]:
        print(f"  rejected {sid}: {why}")
    print(f"wrote {len(m['shard_sha256'])} shards and manifest.json to {config.out}")
    return 0


def _range(values):
    if values is None:
        return None
    if len(values) not in (1, 2):
        raise UserError(f"give one value or a LOW HIGH pair, got {values}")
    return (values[0], values[-1])
