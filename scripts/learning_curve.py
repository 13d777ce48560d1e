"""The few-shot learning curve on a robot: MAPE_sum on its test runs after fine-tuning on K runs.

    python scripts/learning_curve.py --model runs/tcn --data records/fr3 --out runs/tcn/curve \
        [--ks 0 5 10 20 all] [--draws 3] [--epochs 5] [--lr 1e-3] [--adapt decoder|all] [--seed 0] \
        [--layers scale coulomb speed lag]

For each K, :func:`tmskills.learn.finetune.finetune` (``tmskills finetune --adapt decoder``) adapts
the model on K of the data's "train" skills (drawn with ``--seed``; ``--draws`` independent
draws per K, the spread over them reported), and every "test" skill is scored
(:func:`tmskills.learn.evaluate.per_skill`): MAPE_sum and the working-step MAPE, beside one
scale fitted on the same K (``sum E_true / sum E_pred``: how much of the gap a bias is) and
each plant layer of ``--layers`` fitted on the same K (:func:`tmskills.learn.finetune.
fit_plant_layer`, what ``tmskills finetune --adapt scale|coulomb|speed|lag`` fits; ``scale`` is that
fitted scale as a layer, with its working-step MAPE). K = 0 is the model as it is; ``all``
every train skill. A K above the skills there are is left out with a note. Writes
``DIR/learning_curve.csv`` (one row per K and draw), ``learning_curve.png`` and prints the
table. The test skills are never fitted on.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from tmskills.data import load_dataset, manifest_of
from tmskills.errors import UserError
from tmskills.io import atomic_write
from tmskills.learn.evaluate import _scaled, load_estimator, per_skill
from tmskills.learn.finetune import LAYER_FORMS, FinetuneConfig, finetune, fit_plant_layer, pick_skills


def _ks(text: str):
    if text == "all":
        return text
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"K must be 0 or more, got {value}")
    return value


def _warn_old_record(data) -> None:
    """A robot record whose runs lack their plan identity (``plan`` in each run of the
    manifest: pattern, seed, f_d, speed, duration, CSV sha256; older records) is read all the
    same, with a warning: the curve needs only the rows."""
    manifest = manifest_of(data)
    runs = manifest.get("runs", []) if manifest.get("source") == "franka" else []
    missing = sum(1 for r in runs if not isinstance(r, dict) or not r.get("plan"))
    if missing:
        print(
            f"learning_curve.py: warning: {data}: {missing} of {len(runs)} runs were recorded "
            f"without their plan identity (an older record); the curve reads their rows only",
            file=sys.stderr,
        )


def curve(
    estimator,
    train: pd.DataFrame,
    test: pd.DataFrame,
    ks,
    draws: int,
    cfg: FinetuneConfig,
    seed: int = 0,
    notes: list | None = None,
    layers=(),
) -> pd.DataFrame:
    """One row per K and draw: K, draw, the skills, MAPE_sum and working-step MAPE (mean, std
    over the test skills) of the fine-tuned model, of the pretrained one times a fitted scale,
    and of the pretrained one with each plant layer of ``layers`` fitted on the same skills
    (``FORM_mape_sum``, ``FORM_mape_active``)."""
    n = train["skill_id"].nunique()
    wanted = sorted({n if k == "all" else k for k in ks})
    if notes is not None and any(k > n for k in wanted):
        notes.append(f"K = {', '.join(str(k) for k in wanted if k > n)} left out: the data has {n} 'train' skills")
    pretrained = per_skill(estimator, test)
    rows = []
    for k in (k for k in wanted if k <= n):
        for draw in range(1 if k in (0, n) else draws):  # K = 0 and K = all have one draw
            if k == 0:
                scored, scaled, used = pretrained, {"mape_sum": {"mean": np.nan, "std": np.nan}}, []
                adapted = dict.fromkeys(layers, pretrained)
            else:
                used = pick_skills(train, k, seed + draw, leave_rest=False, what="'train' skills")
                fit = train[train["skill_id"].isin(used)]
                tuned = finetune(estimator, fit, replace(cfg, seed=seed + draw))
                scored = per_skill(tuned, test)
                scaled = _scaled(estimator, fit, pretrained)[1]
                adapted = {form: per_skill(fit_plant_layer(estimator, fit, form), test) for form in layers}
            by_layer = {}
            for form, part in adapted.items():
                by_layer[f"{form}_mape_sum"] = part["mape_sum"].mean()
                by_layer[f"{form}_mape_active"] = part["mape_active"].mean()
            rows.append(
                {
                    "k": k,
                    "draw": draw,
                    "n_test": len(scored),
                    "mape_sum": scored["mape_sum"].mean(),
                    "mape_sum_std": scored["mape_sum"].std(ddof=0),
                    "mape_active": scored["mape_active"].mean(),
                    "scaled_mape_sum": scaled["mape_sum"]["mean"],
                    "expert_mape_sum": scored["expert_mape_sum"].mean(),
                    **by_layer,
                    "skills": " ".join(used),
                }
            )
    return pd.DataFrame(rows)


def _layers_of(rows: pd.DataFrame) -> list[str]:
    return [c[: -len("_mape_sum")] for c in rows.columns if c.endswith("_mape_sum") and c != "scaled_mape_sum"]


def table(rows: pd.DataFrame) -> str:
    """Markdown: per K the mean over draws (and their spread where there are several); the
    plant layers' MAPE_sum (working-step MAPE) beside the fine-tuned model's."""
    layers = [f for f in _layers_of(rows) if f != "expert"]
    out = [
        "| K | draws | fine-tuned MAPE_sum % | working-step MAPE % | pretrained × fitted scale, MAPE_sum % |"
        + "".join(f" layer {f}, MAPE_sum % (working-step) |" for f in layers),
        "|---|---|---|---|---|" + "---|" * len(layers),
    ]
    for k, part in rows.groupby("k", sort=True):
        spread = f" (draws {part['mape_sum'].min():.2f}–{part['mape_sum'].max():.2f})" if len(part) > 1 else ""
        scale = part["scaled_mape_sum"].mean()
        cells = "".join(
            f" {part[f'{f}_mape_sum'].mean():.2f} ({part[f'{f}_mape_active'].mean():.2f}) |" for f in layers
        )
        out.append(
            f"| {k} | {len(part)} | {part['mape_sum'].mean():.2f}{spread} | "
            f"{part['mape_active'].mean():.2f} | {'–' if np.isnan(scale) else f'{scale:.2f}'} |{cells}"
        )
    return "\n".join(out)


def plot(rows: pd.DataFrame, path, title: str = "") -> Path:
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    fig = Figure(figsize=(5, 3.4), layout="constrained")
    ax = fig.subplots()
    mean = rows.groupby("k", sort=True).agg(
        mape_sum=("mape_sum", "mean"),
        lo=("mape_sum", "min"),
        hi=("mape_sum", "max"),
        scaled=("scaled_mape_sum", "mean"),
    )
    ax.plot(mean.index, mean["mape_sum"], marker="o", label="fine-tuned")
    ax.fill_between(mean.index, mean["lo"], mean["hi"], alpha=0.2, lw=0)
    tuned = mean[mean.index > 0]
    layers = [f for f in _layers_of(rows) if f != "expert"]
    if "scale" not in layers:
        ax.plot(tuned.index, tuned["scaled"], marker="s", ls="--", lw=1, label="pretrained × fitted scale")
    for form, marker in zip(layers, "sD^v"):
        curve_ = rows.groupby("k", sort=True)[f"{form}_mape_sum"].agg(["mean", "min", "max"])
        label = "plant layer: one scale" if form == "scale" else f"plant layer: {form}"
        ax.plot(curve_.index, curve_["mean"], marker=marker, ls="--", lw=1, label=label)
    ax.set(xlabel="K (train skills fitted on)", ylabel="MAPE_sum on the test skills (%)", ylim=(0, None))
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    return Path(path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="run folder (or model.pt) of the estimator")
    p.add_argument("--data", required=True, help="robot record (or dataset) with train and test skills")
    p.add_argument("--out", required=True, help="folder for learning_curve.csv and learning_curve.png")
    p.add_argument(
        "--ks", nargs="+", type=_ks, default=[0, 5, 10, 20, "all"], help="the K to fine-tune on (default 0 5 10 20 all)"
    )
    p.add_argument("--draws", type=int, default=1, help="independent draws of the K skills per K (default 1)")
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--adapt", choices=("decoder", "all"), default="decoder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--layers",
        nargs="*",
        choices=LAYER_FORMS,
        default=list(LAYER_FORMS),
        help="plant layers fitted on the same K (default: all; none: --layers with no value)",
    )
    args = p.parse_args(argv)
    if args.draws < 1:
        raise UserError(f"--draws must be at least 1, got {args.draws}")
    cfg = FinetuneConfig(epochs=args.epochs, lr=args.lr, adapt=args.adapt, seed=args.seed)
    estimator = load_estimator(args.model)
    with warnings.catch_warnings():  # an older record's missing plans: said below, once
        warnings.filterwarnings("ignore", message=".*runs were recorded without their plan")
        df = load_dataset(args.data, splits=("train", "test"))
    train, test = df[df["split"] == "train"], df[df["split"] == "test"]
    if test.empty or train.empty:
        missing = " and ".join(s for s, part in (("'train'", train), ("'test'", test)) if part.empty)
        raise UserError(
            f"--data {args.data} has no {missing} skills: the curve fits on train skills "
            f"and scores test skills (tmskills franka ... --record DIR --split train|test)"
        )
    _warn_old_record(args.data)
    notes: list[str] = []
    rows = curve(estimator, train, test, args.ks, args.draws, cfg, args.seed, notes, tuple(args.layers))
    for note in notes:
        print(f"learning_curve.py: note: {note}", file=sys.stderr)
    out = Path(args.out)
    atomic_write(out / "learning_curve.csv", lambda tmp: rows.to_csv(tmp, index=False))
    title = f"{Path(args.data).name}: {len(test['skill_id'].unique())} test skills, {args.adapt} fine-tuned"
    plot(rows, out / "learning_curve.png", title)
    print(f"{test['skill_id'].nunique()} test skills; expert MAPE_sum {rows['expert_mape_sum'].iloc[0]:.2f} %")
    print(table(rows))
    print(f"wrote learning_curve.csv and learning_curve.png to {out}")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except UserError as exc:  # bad input: one line and exit 2, as the tmskills CLI prints it
        print(f"learning_curve.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
