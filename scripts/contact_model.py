"""How much of a skill's energy is MuJoCo's contact model: the same plans on a box and on flat
height fields of several grids.

The curved training surface is a height field; the planar and inclined zero-shot patches are
boxes. A height field collides with the pad prism by prism (tens of contacts, some on the
prisms' inner side walls, with tilted normals); a box in a few. A plane is a plane, so any
difference in the energy the tank pays for the same plan is the contact model's, not the
geometry's. Prints, per surface: energy relative to the box (mean ± std over the plans),
contacts of the pad, the lowest |n_z| of their normals, and the summed normal force.

    python scripts/contact_model.py [--plans-per-pattern 4] [--grids 0.00625 0.0125 0.025 0.05]
                                    [--friction 0.4] [--json]
"""

from __future__ import annotations

import argparse
import json
from importlib.resources import files

import mujoco
import numpy as np
from tqdm import tqdm

from tmskills.cell.surfaces import Surface, flat, register_surface
from tmskills.data.config import jobs_for, load_config
from tmskills.envs import WipingEnv
from tmskills.schema import energy_from_power
from tmskills.skills.planner import plan_on_surface

SAMPLE_EVERY = 25  # control steps between contact samples


def run(env: WipingEnv, skill) -> dict:
    """Execute ``skill`` without injection; the tank's energy and contact statistics in contact."""
    u = env.unwrapped
    obs, info = u.reset(seed=0, options={"skill": skill, "tank_energy_j": 200.0})
    power, samples, force6 = [info["power"]], [], np.zeros(6)
    for k in range(1, len(skill)):
        obs, _, terminated, truncated, info = u.step(np.zeros(u.action_space.shape))
        power.append(info["power"])
        if k % SAMPLE_EVERY == 0 and skill.time_s[k] > skill.contact_start_s + 1.0:
            pad = [i for i in range(u.data.ncon)
                   if u.cell.pad_geom in (u.data.contact[i].geom1, u.data.contact[i].geom2)]
            normal_n = 0.0
            for i in pad:
                mujoco.mj_contactForce(u.model, u.data, i, force6)
                normal_n += force6[0]
            if pad:
                samples.append((len(pad), min(abs(u.data.contact[i].frame[2]) for i in pad), normal_n))
        if terminated or truncated:
            break
    energy = float(energy_from_power(np.asarray(power), skill.time_s[:len(power)])[-1])
    s = np.array(samples) if samples else np.full((1, 3), np.nan)
    return {"energy_j": energy, "contacts": float(s[:, 0].mean()), "min_abs_nz": float(s[:, 1].min()),
            "normal_force_n": float(s[:, 2].mean())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plans-per-pattern", type=int, default=4)
    p.add_argument("--grids", type=float, nargs="+", default=[0.00625, 0.0125, 0.025, 0.05],
                   help="height-field grid spacings (m); 0.0125 is the curved surface's")
    p.add_argument("--friction", type=float, default=0.4, help="mu of pad and surface")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    names = ["planar"]
    for grid in args.grids:
        names.append(register_surface(Surface(f"flat_hfield_{grid * 1000:g}mm", height=flat,
                                              grid_m=grid)).name)
    # The first skills of each pattern of the default dataset's planar zero-shot set: its seeds
    # and draws of f_d, speed and duration (configs/collect.toml), planned on a noisy scan.
    config = load_config(files("tmskills.configs") / "collect.toml")
    jobs = [j for j in jobs_for(config) if j.surface == "planar" and j.friction == config.frictions[0]]
    plans = []
    for pattern in config.patterns:
        for job in [j for j in jobs if j.pattern == pattern][:args.plans_per_pattern]:
            try:
                plans.append(plan_on_surface("planar", pattern, job.seed, job.force_n, job.speed_m_s,
                                             job.duration_s, scan_noise_m=config.scan_noise_m))
            except ValueError:  # a path that does not fit the patch: collect rejects it too
                continue
    results = {}
    for name in names:
        env = WipingEnv(surface=name, friction=args.friction)
        results[name] = [run(env, skill) for skill in tqdm(plans, desc=name, leave=False)]
        env.close()
    box = np.array([r["energy_j"] for r in results["planar"]])
    table = {}
    for name, rows in results.items():
        ratio = np.array([r["energy_j"] for r in rows]) / box
        table[name] = {"energy_vs_box_mean": float(ratio.mean()), "energy_vs_box_std": float(ratio.std()),
                       "energy_j_mean": float(np.mean([r["energy_j"] for r in rows])),
                       "contacts": float(np.nanmean([r["contacts"] for r in rows])),
                       "min_abs_nz": float(np.nanmin([r["min_abs_nz"] for r in rows])),
                       "normal_force_n": float(np.nanmean([r["normal_force_n"] for r in rows]))}
    if args.json:
        print(json.dumps({"plans": len(plans), "friction": args.friction, "surfaces": table}, indent=2))
        return
    print(f"{len(plans)} plans of the planar zero-shot set, mu = {args.friction}")
    print(f"{'surface':24s} {'energy / box':>14s} {'contacts':>9s} {'min |n_z|':>10s} {'sum f_n (N)':>12s}")
    for name, t in table.items():
        print(f"{name:24s} {t['energy_vs_box_mean']:7.3f} ± {t['energy_vs_box_std']:.3f} "
              f"{t['contacts']:9.1f} {t['min_abs_nz']:10.3f} {t['normal_force_n']:12.2f}")


if __name__ == "__main__":
    main()
