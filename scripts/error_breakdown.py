"""Where the estimator's error sits: by phase of the skill, by pattern, by power level.

    python scripts/error_breakdown.py --model runs/tcn --data data/default \
        [--split test] [--surface curved] [--friction 0.4] [--out runs/tcn/eval/breakdown.png]

Prints the phase table (:func:`tmskills.learn.breakdown.phase_table`) and MAPE_sum per
pattern, and draws the three-panel picture. Reads the split you name: keep model selection on
``val``; ``test`` and ``zeroshot`` are for reporting.
"""

from __future__ import annotations

import argparse

import numpy as np

from tmskills.data import load_dataset
from tmskills.errors import UserError
from tmskills.learn.breakdown import phase_table, plot_breakdown, step_errors
from tmskills.learn.evaluate import load_estimator, per_skill


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="training run folder (holds model.pt)")
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--split", default="test", choices=("train", "val", "test", "zeroshot"))
    p.add_argument("--surface", default="curved")
    p.add_argument("--friction", type=float, default=0.4)
    p.add_argument("--out", help="PNG path (default MODEL/eval/breakdown_SURFACE_SPLIT.png)")
    args = p.parse_args(argv)

    estimator = load_estimator(args.model)
    df = load_dataset(args.data, splits=(args.split,))
    df = df[(df["surface"] == args.surface) & np.isclose(df["friction"], args.friction)]
    if df.empty:
        raise UserError(f"no {args.surface} skills at mu = {args.friction:g} in split {args.split!r}")
    steps = step_errors(estimator, df)
    skills = per_skill(estimator, df)
    print(f"{args.surface}, split {args.split}, mu = {args.friction:g}: {skills.shape[0]} skills")
    print(phase_table(steps).round(2).to_string(index=False))
    skills = skills.assign(bias_pct=100 * (skills["energy_pred_j"] - skills["energy_true_j"]) / skills["energy_true_j"])
    by_pattern = skills.groupby("pattern").agg(
        skills=("mape_sum", "size"),
        mape_sum=("mape_sum", "mean"),
        mape_sum_max=("mape_sum", "max"),
        bias_pct=("bias_pct", "mean"),
    )
    print(
        "\nPer pattern: MAPE_sum (%, mean and max) and the signed energy error (%, "
        "prediction over label)\n" + by_pattern.round(2).to_string()
    )
    print(f"all: MAPE_sum {skills['mape_sum'].mean():.2f} %, signed {skills['bias_pct'].mean():+.2f} %")
    out = args.out or f"{args.model}/eval/breakdown_{args.surface}_{args.split}.png"
    print(f"wrote {plot_breakdown(steps, skills, out, f'{args.surface} {args.split} skills')}")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except UserError as exc:  # bad input: one line, as the tmskills CLI prints it
        raise SystemExit(f"error: {exc}") from None
