"""Evaluate a trained estimator against the expert estimate: the paper's tables and figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from tmskills.errors import UserError
from tmskills.limits import MAX_EPOCHS, check_int

HELP = (
    "evaluate an estimator: test set, zero-shot surfaces, friction transfer, fine-tuning; "
    "writes results.json, results.csv and eval/power_*.png to the run folder"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="run folder (or model.pt) of the estimator")
    p.add_argument("--data", required=True, help="dataset folder (written by `tmskills collect`)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.add_argument(
        "--baselines",
        nargs="+",
        default=[],
        metavar="RUN",
        help="more runs to score on the same sets (e.g. runs/lstm runs/gru)",
    )
    p.add_argument(
        "--friction-model",
        metavar="RUN",
        help="a run trained with --friction-input, scored beside the model at every mu",
    )
    p.add_argument(
        "--finetune",
        type=int,
        default=0,
        metavar="K",
        help="fine-tune the decoder on K skills of each zero-shot surface, scored on the "
        "rest; for a test split of the data's own (a robot record's), on K of its "
        "train skills, scored on all its test skills (0: skip)",
    )
    p.add_argument("--finetune-epochs", type=int, default=5, help="epochs of fine-tuning (default 5)")
    p.add_argument("--out", help="folder for results and pictures (default: the run folder)")
    p.add_argument("--no-plots", action="store_true", help="skip the power-trajectory pictures")


def run(args: argparse.Namespace) -> int:
    from tmskills.data import load_dataset, manifest_of
    from tmskills.learn import evaluate as ev
    from tmskills.learn.checkpoint import model_file
    from tmskills.learn.finetune import FinetuneConfig

    check_int("--finetune", args.finetune, 0)
    check_int("--finetune-epochs", args.finetune_epochs, 1, MAX_EPOCHS)
    model = model_file(args.model)
    out = Path(args.out) if args.out else model.parent
    if not args.out:
        _check_not_another_datas(out, args.data)
    estimator = ev.load_estimator(model)
    baselines = ev.load_baselines(args.baselines, estimator.model.cfg.kind)
    friction_model = ev.load_estimator(args.friction_model) if args.friction_model else None
    if friction_model is not None and "friction" not in friction_model.static_inputs:
        raise UserError(
            f"--friction-model {args.friction_model} was trained without "
            f"--friction-input; give a model that takes mu as an input"
        )
    record = manifest_of(args.data).get("source") == "franka"  # a robot record: fit its train runs
    # The train split only for fine-tuning on a record's train runs (never scored).
    df = load_dataset(args.data, splits=ev.SCORED_SPLITS + (("train",) if args.finetune and record else ()))
    if not df["split"].isin(ev.SCORED_SPLITS).any():
        splits = manifest_of(args.data).get("splits") or {}
        held = ", ".join(f"{n} {name}" for name, n in sorted(splits.items()) if n) or "none"
        raise UserError(
            f"--data {args.data} has no 'test' or 'zeroshot' skills to score (it holds "
            f"{held}); evaluation never scores the splits a model trains on: record "
            f"test runs (tmskills franka ... --record DIR --split test) or collect some"
        )
    results, skills = ev.evaluate(
        estimator,
        df,
        baselines=baselines,
        friction_model=friction_model,
        finetune_k=args.finetune,
        finetune_config=FinetuneConfig(epochs=args.finetune_epochs),
        finetune_on_train=record,
    )
    results["model_path"], results["data"] = str(Path(args.model)), str(args.data)
    ev.write_results(out, results, skills)
    if not args.no_plots:
        ev.plot_sets(estimator, df, skills, out / "eval")
    if args.json:
        print(ev.to_json(results))
    else:
        print(ev.markdown_tables(results))
        pictures = "" if args.no_plots else " and eval/power_*.png"
        print(f"\nwrote results.json, results.csv{pictures} to {out}")
    return 0


def _check_not_another_datas(out: Path, data) -> None:
    """The run folder's results.json is one dataset's evaluation (``make evaluate``'s of the
    default data): evaluating another one into it would replace those results. Refused before
    any work unless --out names a folder for it; the same data again is re-evaluated."""
    import json

    try:
        before = json.loads((out / "results.json").read_text()).get("data")
    except (OSError, ValueError, AttributeError):
        return
    if before and Path(before).resolve() != Path(data).resolve():
        raise UserError(
            f"--data {data}: {out / 'results.json'} holds the evaluation on {before}, which this would "
            f"replace; give --out DIR for this one (e.g. --out {out / ('eval_' + Path(data).name)})"
        )
