"""How much of a robot's per-step error a plant layer's time kernel could ever remove.

    python scripts/plant_lag_ceiling.py --model runs/tcn_varied --data runs/robot_sim/data \
        --calibration runs/robot_sim/calibration [--band-s 0.8]

For each test run of ``--data`` (the model's power beside the recorded one, working-step MAPE,
the steps drawing at least 0.05 W), three bounds on a form fitted on that run itself, so
optimistic by construction:
- ``scale``: the run's own energy ratio (what any level correction leaves);
- ``lag``: the best delay and first-order lag of ``tmskills finetune --adapt lag``'s grid with
  that ratio (:func:`tmskills.learn.plant_layer.fit_layer` on the run alone): what any fixed
  time kernel leaves;
- ``warp``: the best monotone time warp of the scaled network power within ``--band-s``
  (dynamic time warping, each recorded step matched to one predicted step): what a layer that
  knew when the robot is where along its plan could leave.

And the energy ratio (recorded / predicted) per pattern over every run of ``--data`` beside the
calibration wipes' (``--calibration``): whether a per-pattern factor from the wipes would fit
the runs (MAPE_sum on the test runs with each pattern's wipe ratio, the pooled ratio for a
pattern without a wipe, against the pooled one).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from tmskills.data import load_dataset
from tmskills.errors import UserError
from tmskills.learn.evaluate import load_estimator
from tmskills.learn.features import frame_arrays
from tmskills.learn.metrics import ACTIVE_THRESHOLD_W, mape_active_pct, mape_sum_pct
from tmskills.learn.plant_layer import fit_layer


def runs_of(est, path: str) -> list[dict]:
    """Every run of a record as fit_layer takes it, with its split and pattern."""
    df = load_dataset(path)
    arrays = frame_arrays(df, est.static_inputs, with_label=True)
    first = df.drop_duplicates("skill_id").set_index("skill_id")
    return [
        {
            "skill_id": a.skill_id,
            "time_s": a.time_s,
            "power_w": a.power_w.astype(float),
            "p_tcn": p,
            "split": first.loc[a.skill_id, "split"],
            "pattern": first.loc[a.skill_id, "pattern"],
        }
        for a, p in zip(arrays, est._predict(arrays, 32))
    ]


def energy(p, t) -> float:
    return float(np.sum(np.asarray(p)[1:] * np.diff(t)))


def warped(pred: np.ndarray, true: np.ndarray, band: int) -> np.ndarray:
    """``pred`` re-timed by the monotone warp (steps of 0 or 1 on either side, within ``band``
    steps of the diagonal) that minimises the summed relative error on the working steps."""
    n = len(true)
    active = np.abs(true) >= ACTIVE_THRESHOLD_W
    big = np.inf
    cost = np.full((n, n), big)
    total = np.full((n, n), big)
    for i in range(n):
        lo, hi = max(0, i - band), min(n, i + band + 1)
        cost[i, lo:hi] = np.abs(pred[lo:hi] - true[i]) / abs(true[i]) if active[i] else 0.0
    total[0, 0] = cost[0, 0]
    for i in range(n):
        lo, hi = max(0, i - band), min(n, i + band + 1)
        for j in range(lo, hi):
            if i == j == 0:
                continue
            best = min(
                total[i - 1, j] if i else big,
                total[i, j - 1] if j else big,
                total[i - 1, j - 1] if i and j else big,
            )
            total[i, j] = cost[i, j] + best
    match, i, j = np.zeros(n, int), n - 1, n - 1
    match[i] = j
    while i or j:
        steps = [(total[i - 1, j - 1], i - 1, j - 1)] if i and j else []
        steps += [(total[i - 1, j], i - 1, j)] if i else []
        steps += [(total[i, j - 1], i, j - 1)] if j else []
        _, i, j = min(steps)
        match[i] = j
    return pred[match]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True)
    p.add_argument("--data", required=True, help="a robot record with test runs")
    p.add_argument("--calibration", required=True, help="a record of the calibration wipes")
    p.add_argument("--band-s", type=float, default=0.8, help="how far the warp may move a step (s)")
    args = p.parse_args(argv)
    est = load_estimator(args.model)
    runs, wipes = runs_of(est, args.data), runs_of(est, args.calibration)
    test = [r for r in runs if r["split"] == "test"]
    if not test or not wipes:
        raise UserError("--data needs test runs and --calibration runs")
    print("| test run | pattern | own scale | own lag (d, tau s) | own warp |")
    print("|---|---|---|---|---|")
    rows = []
    for r in test:
        t, y = r["time_s"], r["power_w"]
        ratio = energy(y, t) / energy(r["p_tcn"], t)
        layer = fit_layer("lag", [r])
        lag = mape_active_pct(layer.apply(r["p_tcn"], time_s=t), y)
        band = int(round(args.band_s / float(np.median(np.diff(t)))))
        warp = mape_active_pct(warped(ratio * r["p_tcn"], y, band), y)
        rows.append((mape_active_pct(ratio * r["p_tcn"], y), lag, warp))
        print(
            f"| {r['skill_id']} | {r['pattern']} | {rows[-1][0]:.2f} | {lag:.2f} "
            f"({layer.delay_s:g}, {layer.tau_s:g}) | {warp:.2f} |",
            flush=True,
        )
    mean = np.mean(rows, axis=0)
    print(f"| mean ({len(test)}) | | {mean[0]:.2f} | {mean[1]:.2f} | {mean[2]:.2f} |")

    ratio_of = {r["skill_id"]: energy(r["power_w"], r["time_s"]) / energy(r["p_tcn"], r["time_s"]) for r in runs}
    wipe_ratio = {w["pattern"]: energy(w["power_w"], w["time_s"]) / energy(w["p_tcn"], w["time_s"]) for w in wipes}
    pooled = sum(energy(w["power_w"], w["time_s"]) for w in wipes) / sum(energy(w["p_tcn"], w["time_s"]) for w in wipes)
    print(f"\nenergy ratio recorded / predicted; wipes pooled {pooled:.3f}")
    all_ratios = np.array(list(ratio_of.values()))
    within = 0.0
    for pattern in sorted({r["pattern"] for r in runs}):
        mine = np.array([ratio_of[r["skill_id"]] for r in runs if r["pattern"] == pattern])
        within += float(np.sum((mine - mine.mean()) ** 2))
        wipe = f"{wipe_ratio[pattern]:.3f}" if pattern in wipe_ratio else "none"
        print(f"{pattern}: runs {mine.mean():.3f} +- {mine.std(ddof=1):.3f} ({len(mine)}), wipe {wipe}")
    share = 1 - within / float(np.sum((all_ratios - all_ratios.mean()) ** 2))
    print(f"share of the runs' ratio variance between patterns: {share:.2f}")
    for name, factor in (("per-pattern wipe", lambda r: wipe_ratio.get(r["pattern"], pooled)), ("pooled", None)):
        errors = [
            mape_sum_pct(
                (factor(r) if factor else pooled) * energy(r["p_tcn"], r["time_s"]), energy(r["power_w"], r["time_s"])
            )
            for r in test
        ]
        print(f"MAPE_sum on the {len(test)} test runs with the {name} factor: {np.mean(errors):.2f} %")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except UserError as exc:
        print(f"plant_lag_ceiling.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
