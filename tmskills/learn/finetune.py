"""Fine-tuning to a new surface: the encoder stays frozen, only the MLP decoder is retrained.

Paper, Sec. "Transferable test": the TCN's features of the desired trajectory are kept and
the output dense layers are fitted on a few skills of the target surface. Freezing the
encoder keeps what was learned from the large curved-surface dataset and leaves only
about 4k parameters (64 filters) to fit, so K skills and a few epochs suffice without overfitting as badly
as retraining everything would. The checkpoint's scaler is kept too: the decoder must
answer in the label space the encoder's features were trained for.

For a new robot, :func:`fit_plant_layer` leaves every weight as it is and fits a plant layer
on the network's power instead (:mod:`tmskills.learn.plant_layer`: one scale, or a scale and
terms of the plan's joint or tool speeds): docs/results.md ("Transfer") measures it against
the decoder's fine-tuning on franky-sim and on the simulator's held-out plants.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from tmskills.errors import UserError
from tmskills.learn.estimator import EnergyEstimator
from tmskills.learn.features import frame_arrays
from tmskills.learn.plant_layer import FORMS, fit_layer
from tmskills.learn.train import (
    INT_LIMITS,
    LOSSES,
    TORCH_SEED_MAX,
    _check_finite,
    encode_skills,
    train_epoch,
    training_windows,
)
from tmskills.limits import MAX_EPOCHS, check_int, check_range
from tmskills.settings import check_fields

ADAPT = ("decoder", "all")  # what gradient steps fit
LAYER_FORMS = tuple(FORMS)  # what a plant layer fits (no gradient steps): scale, coulomb, speed


@dataclass
class FinetuneConfig:
    """Hyper-parameters of a fine-tuning run (windows as in training; a larger rate, few epochs)."""

    epochs: int = 5
    lr: float = 1e-3
    batch_size: int = 32
    window: int = 100
    stride: int = 10
    loss: str = "mape"
    seed: int = 0
    adapt: str = "decoder"  # decoder (the encoder frozen) | all (every weight, from the model's)
    threads: int = 2  # torch CPU threads: the weights depend on them, as in TrainConfig

    def __post_init__(self):
        """The types as annotated and the ranges of :class:`TrainConfig`'s same settings."""
        check_fields(self)
        check_int("epochs (--finetune-epochs)", self.epochs, 1, MAX_EPOCHS)
        for name in ("batch_size", "window", "stride", "threads"):
            check_int(name, getattr(self, name), 1, INT_LIMITS[name])
        check_range("lr", self.lr, 0.0, 1.0, low_open=True)
        check_int("seed", self.seed, 0, TORCH_SEED_MAX)
        if self.loss not in LOSSES:
            raise UserError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.adapt not in ADAPT + LAYER_FORMS:
            raise UserError(f"adapt must be one of {ADAPT + LAYER_FORMS}, got {self.adapt!r}")


def finetune(
    estimator: EnergyEstimator, df: pd.DataFrame, cfg: FinetuneConfig | None = None, on_epoch=None
) -> EnergyEstimator:
    """A copy of ``estimator`` whose decoder is fitted to every skill in ``df`` (any split).

    The encoder's weights are bit-identical to the original's (with ``cfg.adapt == "all"``
    every weight moves, from the original's); ``estimator`` is not changed. ``on_epoch(epoch,
    model, train_loss)`` is called after each epoch (the model in eval mode; the caller may
    validate it).
    """
    cfg = cfg or FinetuneConfig()
    skills = frame_arrays(df, estimator.static_inputs, with_label=True)
    if not skills:
        raise UserError("fine-tuning needs at least one skill")
    _check_finite(skills, "fine-tuning")
    scaler = estimator.scaler
    windows = training_windows(encode_skills(skills, scaler), cfg.window, cfg.stride, estimator.model.cfg)

    model = copy.deepcopy(estimator.model).to(estimator.device)
    frozen = cfg.adapt == "decoder"
    model.encoder.requires_grad_(not frozen)
    torch.manual_seed(cfg.seed)
    shuffle = torch.Generator().manual_seed(cfg.seed)
    optimizer = torch.optim.Adam((model.decoder if frozen else model).parameters(), lr=cfg.lr)
    device = estimator.device
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        for epoch in range(1, cfg.epochs + 1):
            model.train()
            if frozen:
                model.encoder.eval()  # no dropout in the frozen features
            loss = train_epoch(model, optimizer, windows.batches(cfg.batch_size, shuffle), cfg.loss, scaler, device)
            if on_epoch is not None:
                model.eval()
                on_epoch(epoch, model, loss)
    finally:
        torch.set_num_threads(threads)
    model.requires_grad_(True)
    tuned = {
        "skills": [s.skill_id for s in skills],
        "epochs": cfg.epochs,
        "lr": cfg.lr,
        "loss": cfg.loss,
        "threads": cfg.threads,
    }
    if not frozen:
        tuned["adapt"] = cfg.adapt
    # A plant layer was fitted on the old weights' power: the new weights answer for the plant.
    info = {k: v for k, v in dict(estimator.info, finetune=tuned).items() if k != "plant_layer"}
    return EnergyEstimator(model.eval(), scaler, estimator.static_inputs, estimator.dt_s, info, estimator.precision)


def fit_plant_layer(estimator: EnergyEstimator, df: pd.DataFrame, form: str = "scale") -> EnergyEstimator:
    """A copy of ``estimator`` with a plant layer of ``form`` fitted on every skill in ``df``.

    The layer is fitted on the network's own power (a layer the estimator already carries is
    replaced, not stacked); the weights, scaler and everything else are the original's.
    """
    if form not in LAYER_FORMS:
        raise UserError(f"plant layer form must be one of {LAYER_FORMS}, got {form!r}")
    skills = frame_arrays(df, estimator.static_inputs, with_label=True)
    if not skills:
        raise UserError("fitting a plant layer needs at least one skill")
    _check_finite(skills, "the plant layer's")
    info = {k: v for k, v in estimator.info.items() if k != "plant_layer"}
    bare = EnergyEstimator(estimator.model, estimator.scaler, estimator.static_inputs, estimator.dt_s, info)
    power = bare._predict(skills, 32)
    layer = fit_layer(
        form,
        [
            {
                "skill_id": a.skill_id,
                "time_s": a.time_s,
                "power_w": a.power_w,
                "p_tcn": p,
                "position_m": a.position_m,
                "quat": a.quat,
                "twist": a.twist,
            }
            for a, p in zip(skills, power)
        ],
    )
    info = dict(info, plant_layer=layer.to_dict())
    return EnergyEstimator(
        estimator.model, estimator.scaler, estimator.static_inputs, estimator.dt_s, info, estimator.precision
    )


def pick_skills(df: pd.DataFrame, k: int, seed: int = 0, *, leave_rest: bool = True, what: str = "skills") -> list[str]:
    """``k`` skill ids of ``df`` drawn without replacement (seeded), in order of appearance.

    ``leave_rest``: some must be left to evaluate on (the skills are drawn from the set scored);
    otherwise all ``k`` may be taken. ``what`` names the skills in the refusal.
    """
    ids = pd.unique(df["skill_id"])
    if leave_rest and not 0 < k < len(ids):
        raise UserError(f"cannot fine-tune on {k} of {len(ids)} skills and evaluate on the rest")
    if not leave_rest and not 0 < k <= len(ids):
        raise UserError(f"cannot fine-tune on {k} skills: the data has {len(ids)} {what}")
    chosen = set(np.random.default_rng(seed).choice(len(ids), size=k, replace=False).tolist())
    return [str(s) for i, s in enumerate(ids) if i in chosen]
