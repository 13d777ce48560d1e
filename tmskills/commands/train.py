"""Train the energy estimator (TCN, or an LSTM / GRU baseline) on a collected dataset."""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import MISSING, fields
from importlib.resources import files

from tmskills.learn.train import TrainConfig

HELP = "train the power/energy estimator on a dataset; writes model.pt, history.csv, loss.png"
DEFAULT_CONFIG = files("tmskills.configs") / "train.toml"
CHOICES = {
    "model": ("tcn", "lstm", "gru"),
    "loss": ("mape", "mse"),
    "device": ("auto", "cpu", "cuda"),
    "lr_schedule": ("constant", "cosine"),
}


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(","))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset folder (written by `tmskills collect`)")
    p.add_argument("--out", help="run folder (default runs/MODEL, e.g. runs/tcn)")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="TOML config (default configs/train.toml)")
    p.add_argument("--preset", help="a [presets.NAME] table of the config, e.g. 'paper' (the paper's hyper-parameters)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--init-from",
        metavar="RUN",
        help="start from this run's (or model.pt's) weights and scaler instead of random "
        "ones (its network must match: same --model, --filters, ...)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the training run already in --out once the new one has succeeded (otherwise refused)",
    )
    # One flag per TrainConfig field, so the command line can never miss a setting.
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not MISSING else None
        if isinstance(default, bool):
            p.add_argument(
                flag,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=f"(config default {str(default).lower()})",
            )
        elif isinstance(default, tuple):
            p.add_argument(flag, type=_ints, help=f"comma-separated (config default {','.join(map(str, default))})")
        else:
            p.add_argument(flag, type=type(default), choices=CHOICES.get(f.name), help=f"(config default {default})")


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    return TrainConfig.load(
        args.config, preset=args.preset, **{f.name: getattr(args, f.name) for f in fields(TrainConfig)}
    )


def run(args: argparse.Namespace) -> int:
    from tmskills.data import load_dataset, manifest_of
    from tmskills.learn.run_folder import check_run_folder
    from tmskills.learn.train import train

    config = config_from_args(args)
    out = f"runs/{config.model}" if args.out is None else args.out
    check_run_folder(out, args.overwrite)  # before the data is read: fail fast
    init = None
    if args.init_from is not None:
        from tmskills.learn.checkpoint import model_file
        from tmskills.learn.estimator import EnergyEstimator
        from tmskills.learn.train import _check_init

        init = EnergyEstimator.load(model_file(args.init_from))
        _check_init(init, config, args.init_from)
    frame = load_dataset(args.data)
    manifest = json.dumps(manifest_of(args.data), sort_keys=True).encode()
    result = train(
        frame,
        config,
        out_dir=out,
        manifest_hash=hashlib.sha256(manifest).hexdigest(),
        progress=not args.quiet,
        overwrite=args.overwrite,
        init=init,
        init_name=args.init_from,
    )
    best = result.history.loc[result.history["epoch"] == result.best_epoch].iloc[0]
    print(
        f"{config.model}: best epoch {result.best_epoch} of {len(result.history)}, "
        f"val {config.loss} {best['val_loss']:.4g}, val MAE {best['val_mae_w']:.4g} W"
    )
    print(f"wrote model.pt, history.csv and loss.png to {out}")
    if not result.learned:
        print(
            f"tmskills train: warning: the best validation loss {best['val_loss']:.4g} is no better "
            f"than the untrained network's {result.untrained_val_loss:.4g}: the model learned "
            f"nothing (check --lr, --epochs and the data)",
            file=sys.stderr,
        )
    return 0
