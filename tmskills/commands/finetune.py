"""Fine-tune a trained estimator on a few skills of a new robot or surface: a new run folder."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from pathlib import Path

from tmskills.errors import UserError
from tmskills.limits import MAX_EPOCHS, check_int

HELP = (
    "adapt a trained estimator to a new robot on K of a dataset's 'train' skills (a robot "
    "record's runs): a fitted plant layer (--adapt lag, the default) or fine-tuned weights; "
    "writes a new run folder (model.pt; history.csv and loss.png for fine-tuned weights)"
)
# tmskills.learn.plant_layer.FORMS, spelled out so that the parser (built for every command)
# does not import numpy; tests/test_plant_layer.py holds the two equal.
LAYERS = ("scale", "coulomb", "speed", "lag")
WEIGHTS = ("decoder", "all")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="run folder (or model.pt) of the estimator to adapt")
    p.add_argument(
        "--data",
        required=True,
        help="dataset or robot record; its 'train' skills are fitted, its 'val' skills "
        "(if any) are scored after each epoch",
    )
    p.add_argument("--out", required=True, help="the new run folder (never the model's own)")
    p.add_argument(
        "--skills", type=int, metavar="K", help="fine-tune on K of the 'train' skills, drawn with --seed (default: all)"
    )
    p.add_argument("--seed", type=int, default=0, help="which K skills, and the window order (default 0)")
    p.add_argument("--epochs", type=int, help="epochs of fine-tuning, --adapt decoder|all only (default 5)")
    p.add_argument("--lr", type=float, help="learning rate, --adapt decoder|all only (default 1e-3)")
    p.add_argument(
        "--adapt",
        choices=LAYERS + WEIGHTS,
        default="lag",
        help="what is fitted: a plant layer on the network's power, 'lag' (the default: one "
        "factor on the power through a fitted delay and first-order lag, a robot that tracks its "
        "plan later; as accurate in energy as 'scale' and the most accurate per step on a new "
        "robot, docs/results.md 'Transfer'), 'scale' (one factor), 'coulomb' (and the joint "
        "Coulomb friction's power of the plan's joint speeds), 'speed' (and a term in the tool "
        "speed); or the weights by gradient steps: 'decoder' "
        "(the encoder frozen) or 'all'",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace the run already in --out once fine-tuning has succeeded"
    )
    p.add_argument("--quiet", action="store_true", help="no per-epoch lines")


def _at_training_friction(estimator, pool):
    """A model without friction input adapts on its training friction's skills, as it was
    trained; where the data holds none (a record at the friction it was recorded with), on
    all of them, with a note."""
    import numpy as np

    mu = (estimator.info.get("train_config") or {}).get("train_friction")
    if "friction" in estimator.static_inputs or mu is None or pool.empty:
        return pool
    at_mu = pool[np.isclose(pool["friction"].to_numpy(float), float(mu))]
    if at_mu.empty:
        held = ", ".join(f"{f:g}" for f in sorted(set(np.round(pool["friction"].astype(float), 6))))
        print(
            f"tmskills finetune: note: the 'train' skills hold no friction {float(mu):g} (the "
            f"model's training friction); fine-tuning at the one(s) they hold, {held}",
            file=sys.stderr,
        )
        return pool
    return at_mu


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import pandas as pd

    from tmskills.data import load_dataset, manifest_of
    from tmskills.learn.checkpoint import model_file
    from tmskills.learn.estimator import EnergyEstimator
    from tmskills.learn.features import frame_arrays
    from tmskills.learn.finetune import FinetuneConfig, finetune, pick_skills
    from tmskills.learn.run_folder import TrainingFailed, check_run_folder, staged_run
    from tmskills.learn.train import _check_finite, _validate, encode_skills, write_history

    if args.skills is not None:
        check_int("--skills", args.skills, 1)
    layer = args.adapt in LAYERS
    epochs = 5 if args.epochs is None else args.epochs
    check_int("--epochs", epochs, 1, MAX_EPOCHS)
    cfg = FinetuneConfig(epochs=epochs, lr=1e-3 if args.lr is None else args.lr, seed=args.seed, adapt=args.adapt)
    base = model_file(args.model)
    out = check_run_folder(args.out, args.overwrite)  # before any data is read: fail fast
    if out.resolve() == base.parent.resolve():
        raise UserError(
            f"--out {args.out} is the folder of the model being fine-tuned; write the "
            f"fine-tuned model to a new folder (the original stays what it was)"
        )
    estimator = EnergyEstimator.load(base)
    df = load_dataset(args.data, splits=("train", "val"))
    pool = _at_training_friction(estimator, df[df["split"] == "train"])
    n = pool["skill_id"].nunique()
    if n == 0:
        splits = manifest_of(args.data).get("splits") or {}
        held = ", ".join(f"{k} {name}" for name, k in sorted(splits.items()) if k) or "none"
        raise UserError(
            f"--data {args.data} has no 'train' skills to fine-tune on (it holds "
            f"{held}); record runs with --split train"
        )
    k = n if args.skills is None else args.skills
    if k > n:
        where = "" if n == df.loc[df["split"] == "train", "skill_id"].nunique() else " at the model's training friction"
        raise UserError(
            f"--skills {k}: --data {args.data} has only {n} 'train' skills{where}; ask for at most {n}, or record more"
        )
    used = pick_skills(pool, k, args.seed, leave_rest=False, what="'train' skills")
    fit = pool[pool["skill_id"].isin(used)]
    val_skills = frame_arrays(df[df["split"] == "val"], estimator.static_inputs, with_label=True)
    _check_finite(val_skills, "val")
    val_items = encode_skills(val_skills, estimator.scaler)
    device = estimator.device

    def val_scores(model) -> tuple[float, float]:
        return _validate(model, val_items, cfg, estimator.scaler, device) if val_items else (math.nan, math.nan)

    before = val_scores(estimator.model)[0]
    history, t0 = [], time.perf_counter()

    def on_epoch(epoch, model, train_loss):
        val_loss, val_mae_w = val_scores(model)
        if not math.isfinite(train_loss):
            raise TrainingFailed(
                f"fine-tuning diverged at epoch {epoch} (train loss {train_loss:.4g}); lower --lr", keep=False
            )
        history.append(
            {
                "epoch": epoch,
                "train_loss": train_loss,
                "val_loss": val_loss,
                "val_mae_w": val_mae_w,
                "time_s": time.perf_counter() - t0,
            }
        )
        if not args.quiet:
            print(f"epoch {epoch}: train {train_loss:.4g}  val {val_loss:.4g}  val MAE {val_mae_w:.4g} W")

    manifest = json.dumps(manifest_of(args.data), sort_keys=True).encode()
    if layer and (args.epochs is not None or args.lr is not None):
        flags = " and ".join(f for f, v in (("--epochs", args.epochs), ("--lr", args.lr)) if v is not None)
        print(
            f"tmskills finetune: note: {flags} set the gradient steps of --adapt decoder|all; --adapt "
            f"{args.adapt} fits a plant layer without them (they are not used)",
            file=sys.stderr,
        )
    if layer:
        return _fit_layer(args, estimator, base, out, fit, used, k, n, df[df["split"] == "val"], manifest)
    with staged_run(out, args.overwrite) as stage:
        tuned = finetune(estimator, fit, cfg, on_epoch)
        tuned.info["finetune"] = {
            **_provenance(args, cfg.adapt, cfg.seed, estimator, base, used, k, n, manifest),
            "epochs": cfg.epochs,
            "lr": cfg.lr,
            "loss": cfg.loss,
            "val_loss_before": None if math.isnan(before) else before,
        }
        tuned.save(stage / "model.pt")
        write_history(stage, pd.DataFrame(history), cfg.loss)
    last = history[-1]["val_loss"]
    scored = (
        f"; val {cfg.loss} {before:.4g} -> {last:.4g} on {len(val_items)} 'val' skills"
        if np.isfinite(last)
        else "; no 'val' skills to score it on"
    )
    print(
        f"fine-tuned the {cfg.adapt} of {base} on {k} of {n} 'train' skills of {args.data}, {cfg.epochs} epochs{scored}"
    )
    print(f"wrote model.pt, history.csv and loss.png to {Path(args.out)}")
    return 0


def _provenance(args, adapt, seed, estimator, base, used, k, n, manifest) -> dict:
    """What a fine-tuned run records of how it was made, the same for a weight fine-tune and a
    plant layer: the skills used, the data and the base model it started from."""
    from tmskills.learn.checkpoint import weights_digest

    return {
        "adapt": adapt,
        "skills": sorted(used),
        "k": k,
        "available": n,
        "seed": seed,
        "split": "train",
        "data": str(args.data),
        "data_manifest_sha256": hashlib.sha256(manifest).hexdigest(),
        "base_model": str(base),
        "base_weights_sha256": weights_digest(estimator.model.state_dict()),
        "base_manifest_hash": estimator.info.get("manifest_hash"),
    }


def _fit_layer(args, estimator, base, out, fit, used, k, n, val, manifest) -> int:
    """``--adapt scale|coulomb|speed|lag``: the plant layer fitted on the K skills, the weights kept;
    the 'val' skills' MAPE_sum before and after, if the data has any."""
    import numpy as np

    from tmskills.learn.evaluate import per_skill
    from tmskills.learn.finetune import fit_plant_layer
    from tmskills.learn.plant_layer import LAG_FORMS
    from tmskills.learn.run_folder import staged_run

    tuned = fit_plant_layer(estimator, fit, args.adapt)
    scored = ""
    if not val.empty:
        before, after = (float(per_skill(e, val)["mape_sum"].mean()) for e in (estimator, tuned))
        scored = f"; val MAPE_sum {before:.2f} -> {after:.2f} % on {val['skill_id'].nunique()} 'val' skills"
    layer = tuned.plant_layer
    assert layer is not None  # fit_plant_layer stores the layer it fitted
    tuned.info["finetune"] = _provenance(args, args.adapt, args.seed, estimator, base, used, k, n, manifest)
    with staged_run(out, args.overwrite) as stage:
        tuned.save(stage / "model.pt")
    coef = ", ".join(f"{t} {c:.4g}" for t, c in zip(layer.terms, layer.coef) if c or t == "p_tcn")
    if layer.form in LAG_FORMS:
        coef += f", delay {layer.delay_s:g} s, lag {layer.tau_s:g} s"
    print(f"fitted a plant layer ({args.adapt}: {coef}) to {base} on {k} of {n} 'train' skills of {args.data}{scored}")
    print(f"wrote model.pt to {Path(args.out)}")
    return 0 if np.isfinite(layer.coef).all() else 1
