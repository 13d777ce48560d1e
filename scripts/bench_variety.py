"""Benchmark: what variety costs to collect, and how much it spreads the energy labels.

Cost: a few shards of each config (evenly spaced over its job list), run in this process one
after the other, the two configs interleaved so a changing load on the machine hits both;
each shard is timed twice, the faster counting. ``cold``: the worker's cache of environments
and scans is emptied before each shard (every shard builds its scenes and scans: an upper
bound); ``warm``: the cache is kept (a worker that meets the same surfaces again). Reported:
seconds per skill, per simulated second (skills' durations differ), and the varied config's
ratio to the default's; then the estimate for the whole collections (skills planned times
seconds per skill, the wall time of the default's full collection scaled by the ratio).

Spread: the energy each timed skill drew (J, and J per simulated second) by surface kind, and
a paired comparison: the same curved-panel plans (seeds, f_d, speed, duration, friction) on the
nominal plant and on each skill's drawn plant, the ratio of their energies.

Sensitivity (``--sensitivity N``): N curved-panel plans on the nominal plant written as a draw
(it must cost what the undrawn plant costs), then with one group of draws at the low and at the
high end of its range, the others nominal, and with every group at the end that costs more:
the envelope of what the ranges can do to a label.

    python scripts/bench_variety.py [--shards 6] [--paired 16] [--sensitivity 0] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import io
import json
import statistics
import time
from pathlib import Path

import numpy as np
import pandas as pd

from tmskills.data.collect import collect_shard, run_job, shard_tasks
from tmskills.data.config import jobs_for, load_config

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {"default": ROOT / "configs" / "collect.toml", "varied": ROOT / "configs" / "collect_varied.toml"}
DEFAULT_FULL_WALL_S = 8.3 * 60  # make collect, 2,880 skills, quiet 2-core machine (README)
# The module (the package exports the function).
collect_mod = importlib.import_module("tmskills.data.collect")


def kind(surface: str) -> str:
    return surface.split("-")[0]


def timed_shards(n_shards: int) -> tuple[dict, pd.DataFrame]:
    configs = {name: load_config(path) for name, path in CONFIGS.items()}
    picked = {}
    for name, config in configs.items():
        tasks = shard_tasks(config, jobs_for(config))
        picked[name] = [tasks[int(i)] for i in np.linspace(0, len(tasks) - 1, n_shards).round()]
    times = {(mode, name): [[] for _ in range(n_shards)] for mode in ("cold", "warm") for name in configs}
    frames = []
    for mode in ("cold", "warm"):
        for rep in range(2):
            for i in range(n_shards):
                for name in configs:
                    if mode == "cold" or (rep == 0 and i == 0):
                        collect_mod._WORKER_CACHE.clear()
                    task = picked[name][i]
                    start = time.perf_counter()
                    result = collect_shard(task)
                    times[(mode, name)][i].append(time.perf_counter() - start)
                    if mode == "cold" and rep == 0 and result.payload is not None:
                        rows = pd.read_parquet(io.BytesIO(result.payload))
                        rows["config"] = name
                        frames.append(rows)
    report = {"shards": n_shards}
    for name, config in configs.items():
        jobs = [j for t in picked[name] for j in t.jobs]
        sim_s = sum(j.duration_s + 0.6 for j in jobs)
        entry = {"skills": len(jobs), "simulated_s": round(sim_s, 1), "skills_planned_full": config.planned_skills()}
        for mode in ("cold", "warm"):
            best = sum(min(t) for t in times[(mode, name)])
            entry[mode] = {
                "seconds": round(best, 2),
                "s_per_skill": round(best / len(jobs), 4),
                "s_per_sim_s": round(best / sim_s, 4),
            }
        report[name] = entry
    for mode in ("cold", "warm"):
        d, v = report["default"][mode], report["varied"][mode]
        per_skill = v["s_per_skill"] / d["s_per_skill"]
        full = (
            report["varied"]["skills_planned_full"]
            * v["s_per_skill"]
            / (report["default"]["skills_planned_full"] * d["s_per_skill"])
        )
        report[f"ratio_{mode}"] = {
            "per_skill": round(per_skill, 3),
            "per_sim_s": round(v["s_per_sim_s"] / d["s_per_sim_s"], 3),
            "full_collection": round(full, 3),
            "full_collection_min": round(full * DEFAULT_FULL_WALL_S / 60, 1),
        }
    return report, pd.concat(frames, ignore_index=True)


def energy_table(frame: pd.DataFrame) -> list[dict]:
    per_skill = frame.groupby(["config", "skill_id"]).agg(
        surface=("surface", "first"), energy_j=("energy_drawn_j", "sum"), t_s=("t_s", "max")
    )
    per_skill["kind"] = per_skill["surface"].map(kind)
    per_skill["j_per_s"] = per_skill["energy_j"] / per_skill["t_s"]
    rows = []
    for (config, k), g in per_skill.groupby(["config", "kind"]):
        rows.append(
            {
                "config": config,
                "kind": k,
                "skills": len(g),
                "energy_j_mean": round(float(g.energy_j.mean()), 3),
                "energy_j_std": round(float(g.energy_j.std(ddof=0)), 3),
                "j_per_s_mean": round(float(g.j_per_s.mean()), 4),
                "j_per_s_cv": round(float(g.j_per_s.std(ddof=0) / g.j_per_s.mean()), 3),
            }
        )
    return rows


def paired(n: int) -> dict:
    """The same curved plans on the nominal plant and on each skill's drawn plant."""
    varied = load_config(CONFIGS["varied"])
    jobs = [j for j in jobs_for(varied) if j.surface == "curved" and j.friction == 0.4]
    jobs = [jobs[int(i)] for i in np.linspace(0, len(jobs) - 1, n).round()]
    ratios, drawn, nominal = [], [], []
    for job in jobs:
        energies = []
        for plant in (None, job.dynamics):
            frame, why, _ = run_job(dataclasses.replace(job, dynamics=plant), varied)
            energies.append(None if frame is None else float(frame["energy_drawn_j"].sum()))
        if None not in energies:
            nominal.append(energies[0])
            drawn.append(energies[1])
            ratios.append(energies[1] / energies[0])
    return {
        "skills": len(ratios),
        "nominal_j_mean": round(statistics.fmean(nominal), 3),
        "drawn_j_mean": round(statistics.fmean(drawn), 3),
        "ratio_mean": round(statistics.fmean(ratios), 3),
        "ratio_std": round(statistics.pstdev(ratios), 3),
        "ratio_min": round(min(ratios), 3),
        "ratio_max": round(max(ratios), 3),
    }


def nominal_plant():
    from tmskills.cell import robot, tool, variety

    return variety.Dynamics(
        tuple(float(v) for v in robot.JOINT_COULOMB),
        tuple(float(v) for v in robot.JOINT_VISCOUS),
        (robot.ARMATURE,) * 7,
        (1.0,) * 7,
        tool.HOLDER_MASS_KG,
        0.0,
        tool.PAD_SPRING_N_M,
        tool.PAD_DAMPING_N_S_M,
    )


def sensitivity(n: int) -> dict:
    from tmskills.cell import variety as v

    varied = load_config(CONFIGS["varied"])
    jobs = [j for j in jobs_for(varied) if j.surface == "curved" and j.friction == 0.4]
    jobs = [jobs[int(i)] for i in np.linspace(0, len(jobs) - 1, n).round()]
    nominal = nominal_plant()
    groups = {
        "joint_frictionloss_n_m": lambda end: tuple(r[end] for r in v.COULOMB_RANGE_N_M),
        "joint_damping_n_m_s": lambda end: tuple(r[end] for r in v.VISCOUS_RANGE_N_M_S),
        "armature_kg_m2": lambda end: (v.ARMATURE_RANGE[end],) * 7,
        "link_scale": lambda end: (v.LINK_SCALE_RANGE[end],) * 7,
        "tool_mass_kg": lambda end: v.TOOL_MASS_RANGE_KG[end],
        "ft_noise_n": lambda end: v.FT_NOISE_RANGE_N[end],
        "pad_stiffness_n_m": lambda end: v.PAD_STIFFNESS_RANGE_N_M[end],
        "pad_damping_n_s_m": lambda end: v.PAD_DAMPING_RANGE_N_S_M[end],
    }

    def energy(job, plant):
        frame, why, _ = run_job(dataclasses.replace(job, dynamics=plant), varied)
        return None if frame is None else float(frame["energy_drawn_j"].sum())

    base = {j.skill_id: energy(j, None) for j in jobs}
    jobs = [j for j in jobs if base[j.skill_id] is not None]
    as_draw = [energy(j, nominal) / base[j.skill_id] for j in jobs]
    report = {"skills": len(jobs), "nominal_as_draw_ratio": [round(min(as_draw), 6), round(max(as_draw), 6)]}
    worst = {}
    for key, at in groups.items():
        ratios = {}
        for end, label in ((0, "low"), (1, "high")):
            plant = dataclasses.replace(nominal, **{key: at(end)})
            r = [energy(j, plant) / base[j.skill_id] for j in jobs]
            ratios[label] = round(statistics.fmean(r), 4)
        report[key] = ratios
        worst[key] = at(1 if ratios["high"] >= ratios["low"] else 0)
    r = [energy(j, dataclasses.replace(nominal, **worst)) / base[j.skill_id] for j in jobs]
    report["all_at_the_costlier_end"] = {
        "mean": round(statistics.fmean(r), 4),
        "min": round(min(r), 4),
        "max": round(max(r), 4),
    }
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shards", type=int, default=6)
    parser.add_argument("--paired", type=int, default=16)
    parser.add_argument(
        "--sensitivity",
        type=int,
        default=0,
        help="only this: N curved plans, one group of draws at a time at each end of its range",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.sensitivity:
        report = sensitivity(args.sensitivity)
        if args.json:
            print(json.dumps(report, indent=1))
            return
        print(
            f"{report['skills']} curved plans; the nominal plant as a draw costs "
            f"{report['nominal_as_draw_ratio']} x the undrawn plant"
        )
        for key, value in report.items():
            if isinstance(value, dict) and "low" in value:
                print(f"  {key:24s} low end {value['low']:.4f}x   high end {value['high']:.4f}x")
        a = report["all_at_the_costlier_end"]
        print(f"  every group at its costlier end: {a['mean']}x ({a['min']} - {a['max']})")
        return
    report, frame = timed_shards(args.shards)
    report["energy"] = energy_table(frame)
    report["paired_curved"] = paired(args.paired)
    if args.json:
        print(json.dumps(report, indent=1))
        return
    for name in CONFIGS:
        r = report[name]
        print(
            f"{name}: {r['skills']} skills ({r['simulated_s']} s simulated); "
            + "; ".join(
                f"{m}: {r[m]['seconds']} s = {r[m]['s_per_skill']} s/skill, {r[m]['s_per_sim_s']} s per simulated s"
                for m in ("cold", "warm")
            )
        )
    for mode in ("cold", "warm"):
        r = report[f"ratio_{mode}"]
        print(
            f"varied / default ({mode}): {r['per_skill']}x per skill, {r['per_sim_s']}x per simulated s; "
            f"whole collections {r['full_collection']}x (~{r['full_collection_min']} min on the "
            f"machine where the default takes 8.3)"
        )
    print("energy per skill by surface kind (the timed shards):")
    for row in report["energy"]:
        print(
            f"  {row['config']:8s} {row['kind']:16s} n={row['skills']:3d}  E = {row['energy_j_mean']:.3f} "
            f"+- {row['energy_j_std']:.3f} J   E/t = {row['j_per_s_mean']:.4f} W (cv {row['j_per_s_cv']})"
        )
    p = report["paired_curved"]
    print(
        f"paired curved plans, drawn plant / nominal: {p['ratio_mean']} +- {p['ratio_std']} "
        f"({p['ratio_min']} - {p['ratio_max']}, n = {p['skills']}; nominal {p['nominal_j_mean']} J, "
        f"drawn {p['drawn_j_mean']} J)"
    )


if __name__ == "__main__":
    main()
