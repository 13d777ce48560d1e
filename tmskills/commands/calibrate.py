"""Calibrate a trained estimator's energy margin on the validation split; store it in model.pt."""

from __future__ import annotations

import argparse
import json
import sys

from tmskills.limits import check_range

HELP = (
    "calibrate the schedule's energy margin on the 'val' split (split conformal) and store "
    "it in the model's checkpoint (for `tmskills safety --margin auto`)"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="training run folder (with model.pt) or a model.pt")
    p.add_argument(
        "--data",
        required=True,
        help="dataset folder or robot record (its 'val' split is used, never 'test'; "
        "without val skills, the train skills of data the model was not trained on)",
    )
    p.add_argument(
        "--level", type=float, default=0.95, help="fraction of unseen skills the bound must cover (default 0.95)"
    )
    p.add_argument(
        "--confidence",
        type=float,
        default=None,
        help="training-conditional bound: cover --level of unseen skills with this "
        "confidence over the calibration draw (e.g. 0.9; default: the plain "
        "split-conformal bound, --level on average)",
    )
    p.add_argument(
        "--all-frictions",
        action="store_true",
        help="calibrate on the val skills of every friction, not only the model's training friction",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from tmskills.learn.checkpoint import model_file
    from tmskills.morph import calibration as cal

    level = check_range("--level", args.level, 0.0, 1.0, low_open=True, high_open=True)
    confidence = (
        None
        if args.confidence is None
        else check_range("--confidence", args.confidence, 0.0, 1.0, low_open=True, high_open=True)
    )
    path = model_file(args.model)
    notes: list[str] = []
    calibration, coverage = cal.calibrate_model(
        path, args.data, level, all_frictions=args.all_frictions, confidence=confidence, notes=notes
    )
    for note in notes:
        print(f"tmskills calibrate: note: {note}", file=sys.stderr)
    out = {"model": str(path), "data": str(args.data), **calibration.to_dict()}
    out.pop("scores")
    out["test_coverage"] = None if coverage is None else coverage["coverage"]
    out["test_n_skills"] = 0 if coverage is None else coverage["n_skills"]
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"calibrated {path} on {calibration.n_skills} '{calibration.split}' skills "
            f"({', '.join(calibration.surfaces)}, mu {', '.join(f'{f:g}' for f in calibration.frictions)}): "
            f"E_true <= {calibration.ratio_bound:.4f} x E_pred for {100 * level:g} % of unseen skills"
            f"{'' if confidence is None else f' with {100 * confidence:g} % confidence'} "
            f"(margin {100 * calibration.margin:+.2f} %)"
        )
        if coverage is not None and coverage["n_skills"]:
            print(
                f"test split (not used to calibrate): {100 * coverage['coverage']:.1f} % of "
                f"{coverage['n_skills']} skills under the bound"
            )
    return 0
