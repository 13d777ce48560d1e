"""Few-shot plant adaptation measured in the simulator: calibration wipes on each held-out plant.

    python scripts/plant_layer_sim.py --model runs/tcn_varied --data data/heldout \
        --calibration configs/collect_calibration.toml --per-group 12 --out runs/tcn_varied/plant_layer_sim

Every skill of a held-out set ran on its own drawn plant, recorded in its ``draws`` column. For
a subset (``--per-group`` skills of each surface group, drawn with ``--seed``) the plant is
rebuilt (:class:`tmskills.cell.variety.Dynamics` from the draws, applied as the collector
applies it) and the calibration config's wipes are run on it (:func:`tmskills.data.collect.
run_job`). Each plant layer form of :mod:`tmskills.learn.plant_layer` is fitted on the first K
of those wipes (K = 1 .. all) and the held-out skill is scored with it: MAPE_sum and the
working-step MAPE, beside the model as it is (zero-shot). ``reference`` (with
``--reference-plants M``): the plant's factor against the simulator's own plants instead of
against the network, ``a = sum E_plant / sum E_reference`` over the K wipes, with
``E_reference`` the same wipes' mean energy on M plants drawn from the training ranges (seeds
``[777, m]``): the network's own error on the box's wipes then stays out of the factor. Writes
``DIR/plant_layer_sim.csv`` (one row per skill, form and K, with the wipes' energies) and prints
the table (mean over the skills). ``--robot-calibration REC --robot-data REC2``: the same
``reference`` and ``scale`` factors from a robot's recorded calibration wipes (the calibration
config's skills, matched by pattern), scored on the robot record's test runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from tmskills import schema
from tmskills.cell.variety import Dynamics, draw_dynamics
from tmskills.data import load_dataset
from tmskills.data.collect import run_job
from tmskills.data.config import jobs_for, load_config
from tmskills.errors import UserError
from tmskills.io import atomic_write
from tmskills.learn.evaluate import _groups, load_estimator
from tmskills.learn.metrics import mape_active_pct, mape_sum_pct
from tmskills.learn.plant_layer import FORMS, fit_layer


def skill_dict(rows: pd.DataFrame, p_tcn: np.ndarray) -> dict:
    rows = rows.sort_values("t_s", kind="stable")
    return {
        "skill_id": str(rows["skill_id"].iloc[0]),
        "time_s": rows["t_s"].to_numpy(float),
        "power_w": rows["power_w"].to_numpy(float),
        "position_m": rows[list(schema.DESIRED_POSITION)].to_numpy(float),
        "quat": rows[list(schema.DESIRED_QUAT)].to_numpy(float),
        "twist": rows[list(schema.DESIRED_TWIST)].to_numpy(float),
        "p_tcn": p_tcn,
    }


def plant_of(draws_json: str) -> Dynamics:
    d = dict(json.loads(draws_json)["dynamics"])
    d.pop("ft_bias_n", None)
    return Dynamics(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def scores(pred: np.ndarray, s: dict) -> tuple[float, float]:
    t = s["time_s"]
    e = lambda p: float(np.sum(np.asarray(p)[1:] * np.diff(t)))  # noqa: E731
    return mape_sum_pct(e(pred), e(s["power_w"])), mape_active_pct(pred, s["power_w"])


def robot_factors(est, calibration, data, patterns, e_ref) -> None:
    """Print MAPE_sum on ``data``'s test runs with the 'reference' and 'scale' factors from the
    first K of the robot's calibration wipes (in the calibration config's pattern order)."""
    from tmskills.learn.evaluate import per_skill

    cal = per_skill(est, load_dataset(calibration)).set_index("pattern")
    record = load_dataset(data)
    test = per_skill(est, record[record["split"] == "test"])
    for k in range(1, len(patterns) + 1):
        used = cal.loc[patterns[:k]]
        for name, a in (
            ("reference", used["energy_true_j"].sum() / float(np.sum(e_ref[:k]))),
            ("scale", used["energy_true_j"].sum() / used["energy_pred_j"].sum()),
        ):
            errors = [mape_sum_pct(a * p, t) for p, t in zip(test["energy_pred_j"], test["energy_true_j"])]
            print(
                f"robot: {name} from {k} wipe(s) ({', '.join(patterns[:k])}): factor {a:.4f}, MAPE_sum on "
                f"{len(test)} test runs {np.mean(errors):.2f} %"
            )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True)
    p.add_argument("--data", required=True, help="a varied dataset's held-out skills (with draws)")
    p.add_argument("--calibration", default="configs/collect_calibration.toml")
    p.add_argument("--per-group", type=int, default=12, help="held-out skills per surface group")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--reference-plants", type=int, default=16, help="plants for the 'reference' form (0: none)")
    p.add_argument("--robot-calibration", help="a robot record of the calibration config's wipes")
    p.add_argument("--robot-data", help="a robot record whose test runs the robot's factors are scored on")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    est = load_estimator(args.model)
    df = load_dataset(args.data)
    if "draws" not in df.columns:
        raise UserError(f"--data {args.data} records no draws: it was not collected on drawn plants")
    config = load_config(args.calibration)
    cal_jobs = jobs_for(config)
    firsts = df.drop_duplicates("skill_id").assign(group=lambda f: _groups(f["surface"]))
    rng = np.random.default_rng(args.seed)
    picked = []
    for _, g in firsts.groupby("group", sort=True):
        picked += list(rng.choice(g["skill_id"].to_numpy(), size=min(args.per_group, len(g)), replace=False))
    sub = df[df["skill_id"].isin(picked)]
    sub_pred = est.predict_power_frame(sub)
    rows, t0 = [], time.perf_counter()

    def wipes(plant) -> list[dict]:
        out = []
        for job in cal_jobs:
            frame, why, _ = run_job(dataclasses.replace(job, dynamics=plant), config)
            if frame is None:
                raise RuntimeError(f"calibration wipe {job.skill_id} failed: {why}")
            frame = frame.sort_values("t_s", kind="stable")
            out.append(skill_dict(frame, est.predict_power_frame(frame).to_numpy()))
        return out

    def energy(s: dict, key: str = "power_w") -> float:
        return float(np.sum(np.asarray(s[key])[1:] * np.diff(s["time_s"])))

    reference = [
        [energy(w) for w in wipes(draw_dynamics(np.random.default_rng([777, m])))] for m in range(args.reference_plants)
    ]
    e_ref = np.mean(reference, axis=0) if reference else None
    if e_ref is not None:
        print(f"reference plants: {args.reference_plants}, wipes' mean energy {np.round(e_ref, 4)} J", file=sys.stderr)
    for i, (sid, r) in enumerate(sub.groupby("skill_id", sort=False)):
        target = skill_dict(r, sub_pred.loc[r.sort_values("t_s", kind="stable").index].to_numpy())
        cal = wipes(plant_of(r["draws"].iloc[0]))
        group = _groups(pd.Series([r["surface"].iloc[0]])).iloc[0]
        base = {
            "skill_id": sid,
            "group": group,
            **{f"wipe{j + 1}_j": energy(w) for j, w in enumerate(cal)},
            **{f"wipe{j + 1}_pred_j": energy(w, "p_tcn") for j, w in enumerate(cal)},
        }
        ms, ma = scores(target["p_tcn"], target)
        rows.append({**base, "form": "none", "k": 0, "mape_sum": ms, "mape_active": ma})
        for form in FORMS:
            for k in range(1, len(cal) + 1):
                layer = fit_layer(form, cal[:k])
                ms, ma = scores(
                    layer.apply(
                        target["p_tcn"], target["position_m"], target["quat"], target["twist"], target["time_s"]
                    ),
                    target,
                )
                rows.append({**base, "form": form, "k": k, "mape_sum": ms, "mape_active": ma, "coef": list(layer.coef)})
        for k in range(1, len(cal) + 1) if e_ref is not None else ():
            a = sum(energy(w) for w in cal[:k]) / float(np.sum(e_ref[:k]))
            ms, ma = scores(a * target["p_tcn"], target)
            rows.append({**base, "form": "reference", "k": k, "mape_sum": ms, "mape_active": ma, "coef": [a]})
        print(f"{i + 1}/{len(picked)} {sid}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    if args.robot_calibration and args.robot_data and e_ref is not None:
        robot_factors(est, args.robot_calibration, args.robot_data, [j.pattern for j in cal_jobs], e_ref)
    if not rows:
        return 0
    out = pd.DataFrame(rows)
    atomic_write(Path(args.out) / "plant_layer_sim.csv", lambda tmp: out.to_csv(tmp, index=False))
    table = out.groupby(["form", "k"]).agg(
        mape_sum=("mape_sum", "mean"), mape_active=("mape_active", "mean"), n=("mape_sum", "size")
    )
    print(table.round(2).to_string())
    print(out.groupby(["form", "k", "group"])["mape_sum"].mean().unstack().round(2).to_string())
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except UserError as exc:
        print(f"plant_layer_sim.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
