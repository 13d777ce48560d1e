"""Is the power label physics or discretisation? The same plans on a box and on flat height
fields of several grids, and the same curved plans on the door panel at several grids.

A plane is a plane: whatever the representation, the same plan should cost the tank the same
energy. The pad touches a height field through :mod:`tmskills.cell.smooth_contact` (the
smooth surface through the samples); ``--prisms`` shows MuJoCo's own prism-by-prism contact
for comparison, ``--old-contact`` the contact before (prisms, and MuJoCo's default impedance
for the pad instead of the felt's, tmskills.cell.tool.PAD_SOLIMP). Prints, per surface: energy
relative to the reference (mean ± std over the plans), the pad's contacts, the lowest |n_z| of
their normals, the summed normal force, and the roughness of the per-step power (rms of its
step-to-step change, relative to the reference's); for the curved panel also the force tracking
(RMSE) and contact ratio.

    python scripts/contact_model.py [--plans-per-pattern 2] [--grids 0.00625 0.0125 0.025 0.05]
        [--curved-grids 0.0125 0.00625 0.003125] [--friction 0.4] [--prisms | --old-contact] [--json]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from importlib.resources import files

import mujoco
import numpy as np
from tqdm import tqdm

from tmskills.cell import smooth_contact, tool
from tmskills.cell.surfaces import Surface, flat, get_surface, register_surface
from tmskills.data.config import jobs_for, load_config
from tmskills.envs import WipingEnv
from tmskills.schema import energy_from_power
from tmskills.skills.planner import plan_on_surface

SAMPLE_EVERY = 25  # control steps between contact samples
SETTLED_S = 1.0  # statistics from this long after the first contact on


def run(env: WipingEnv, skill) -> dict:
    """Execute ``skill`` with an ample tank; the tank's energy and contact statistics."""
    u = env.unwrapped
    obs, info = u.reset(seed=0, options={"skill": skill, "tank_energy_j": 200.0})
    power, samples, force6, forces, contact = [info["power"]], [], np.zeros(6), [], []
    for k in range(1, len(skill)):
        obs, _, terminated, truncated, info = u.step(np.zeros(u.action_space.shape))
        power.append(info["power"])
        settled = skill.time_s[k] > skill.contact_start_s + SETTLED_S
        if settled:
            forces.append(info["normal_force"])
            contact.append(info["contact"])
        if k % SAMPLE_EVERY == 0 and settled:
            pad = [i for i in range(u.data.ncon) if u.cell.pad_geom in u.data.contact[i].geom]
            normal_n = 0.0
            for i in pad:
                mujoco.mj_contactForce(u.model, u.data, i, force6)
                normal_n += force6[0]
            if pad:
                samples.append((len(pad), min(abs(u.data.contact[i].frame[2]) for i in pad), normal_n))
        if terminated or truncated:
            break
    power = np.asarray(power)
    settled = skill.time_s[: len(power)] > skill.contact_start_s + SETTLED_S
    s = np.array(samples) if samples else np.full((1, 3), np.nan)
    return {
        "energy_j": float(energy_from_power(power, skill.time_s[: len(power)])[-1]),
        "contacts": float(s[:, 0].mean()),
        "min_abs_nz": float(s[:, 1].min()),
        "normal_force_n": float(s[:, 2].mean()),
        "roughness_w": float(np.sqrt(np.mean(np.diff(power[settled]) ** 2))),
        "force_rmse_n": float(np.sqrt(np.mean((np.array(forces) - skill.force_n) ** 2))),
        "contact_ratio": float(np.mean(contact)),
    }


def plans_of(config, surface: str, per_pattern: int) -> list:
    """The first skills of each pattern of the default dataset's set for ``surface``: its seeds
    and draws of f_d, speed and duration (configs/collect.toml), planned on a noisy scan."""
    jobs = [j for j in jobs_for(config) if j.surface == surface and j.friction == config.frictions[0]]
    plans = []
    for pattern in config.patterns:
        for job in [j for j in jobs if j.pattern == pattern][:per_pattern]:
            try:
                plans.append(
                    plan_on_surface(
                        surface,
                        pattern,
                        job.seed,
                        job.force_n,
                        job.speed_m_s,
                        job.duration_s,
                        scan_noise_m=config.scan_noise_m,
                    )
                )
            except ValueError:  # a path that does not fit the patch: collect rejects it too
                continue
    return plans


def compare(names: list[str], plans: list, friction: float, prisms: bool, old_impedance: bool) -> dict:
    """Each surface's statistics over ``plans``, relative to the first surface's."""
    results = {}
    for name in names:
        env = WipingEnv(surface=name, friction=friction)
        if prisms:
            smooth_contact.unmark(env.model)
        if old_impedance:
            env.model.geom_solimp[env.cell.pad_geom] = tool.MUJOCO_SOLIMP
        results[name] = [run(env, skill) for skill in tqdm(plans, desc=name, leave=False)]
        env.close()
    ref = results[names[0]]
    table = {}
    for name, rows in results.items():
        ratio = np.array([r["energy_j"] / b["energy_j"] for r, b in zip(rows, ref)])
        mean = {key: float(np.nanmean([r[key] for r in rows])) for key in rows[0]}
        table[name] = {
            "energy_vs_ref_mean": float(ratio.mean()),
            "energy_vs_ref_std": float(ratio.std()),
            **mean,
            "min_abs_nz": float(np.nanmin([r["min_abs_nz"] for r in rows])),
            "roughness_vs_ref": mean["roughness_w"] / np.mean([b["roughness_w"] for b in ref]),
        }
    return table


def print_table(title: str, table: dict) -> None:
    print(title)
    print(
        f"{'surface':22s} {'energy / ref':>15s} {'contacts':>8s} {'min |n_z|':>9s} {'sum f_n (N)':>11s} "
        f"{'roughness / ref':>15s} {'RMSE (N)':>8s} {'contact':>7s}"
    )
    for name, t in table.items():
        print(
            f"{name:22s} {t['energy_vs_ref_mean']:7.4f} ± {t['energy_vs_ref_std']:.4f} {t['contacts']:8.1f} "
            f"{t['min_abs_nz']:9.3f} {t['normal_force_n']:11.2f} {t['roughness_vs_ref']:15.3f} "
            f"{t['force_rmse_n']:8.3f} {t['contact_ratio']:7.4f}"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plans-per-pattern", type=int, default=2)
    p.add_argument(
        "--grids",
        type=float,
        nargs="*",
        default=[0.00625, 0.0125, 0.025, 0.05],
        help="flat height fields' grid spacings (m), against the box",
    )
    p.add_argument(
        "--curved-grids",
        type=float,
        nargs="*",
        default=[0.0125, 0.00625, 0.003125],
        help="the curved panel's grids (m), against the first (0.0125: the default)",
    )
    p.add_argument("--friction", type=float, default=0.4, help="mu of pad and surface")
    p.add_argument("--prisms", action="store_true", help="MuJoCo's own prism-by-prism height-field contact")
    p.add_argument(
        "--old-contact",
        action="store_true",
        help="the contact before: prisms and MuJoCo's default impedance for the pad",
    )
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    config = load_config(files("tmskills.configs") / "collect.toml")
    prisms, old_impedance = args.prisms or args.old_contact, args.old_contact
    out = {"friction": args.friction, "contact": "old" if old_impedance else "prisms" if prisms else "smooth"}
    if args.grids:
        names = ["planar"] + [
            register_surface(Surface(f"flat_hfield_{g * 1000:g}mm", height=flat, grid_m=g)).name for g in args.grids
        ]
        plans = plans_of(config, "planar", args.plans_per_pattern)
        out["flat"] = {"plans": len(plans), "surfaces": compare(names, plans, args.friction, prisms, old_impedance)}
    if args.curved_grids:
        curved = get_surface("curved")
        names = [
            register_surface(replace(curved, name=f"curved_{g * 1000:g}mm", grid_m=g)).name for g in args.curved_grids
        ]
        plans = plans_of(config, "curved", args.plans_per_pattern)
        out["curved"] = {"plans": len(plans), "surfaces": compare(names, plans, args.friction, prisms, old_impedance)}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for key, what in (
        ("flat", "the planar zero-shot set, against the box"),
        ("curved", "the curved set, against the 12.5 mm grid"),
    ):
        if key in out:
            print_table(
                f"\n{out[key]['plans']} plans of {what}; mu = {args.friction}, {out['contact']} contact",
                out[key]["surfaces"],
            )


if __name__ == "__main__":
    main()
