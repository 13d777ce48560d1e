"""Fine-tuning to a new surface: the encoder stays frozen, only the MLP decoder is retrained.

Paper, Sec. "Transferable test": the TCN's features of the desired trajectory are kept and
the output dense layers are fitted on a few skills of the target surface. Freezing the
encoder keeps what was learned from the large curved-surface dataset and leaves only
about 4k parameters (64 filters) to fit, so K skills and a few epochs suffice without overfitting as badly
as retraining everything would. The checkpoint's scaler is kept too: the decoder must
answer in the label space the encoder's features were trained for.

How long to fit is chosen by cross-validation on the K skills themselves (``select_epochs``):
where the pretrained model is already unbiased, ten skills' worth of fitting moved it away
(measured on the height-field zero-shot sets: MAPE_sum 4.1 -> 7.2 % after 5 epochs), so 0
epochs, the pretrained decoder, is one of the candidates.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from tmskills.errors import UserError
from tmskills.learn.estimator import EnergyEstimator
from tmskills.learn.features import SkillArrays, frame_arrays
from tmskills.learn.metrics import mape_sum_pct
from tmskills.learn.train import encode_skills, train_epoch, training_windows
from tmskills.schema import energy_from_power


@dataclass
class FinetuneConfig:
    """Hyper-parameters of a fine-tuning run (windows as in training; a larger rate, few epochs).

    ``epochs`` is the most it fits; with ``select_epochs`` (and at least ``folds`` skills) the
    number 0..epochs with the lowest held-out MAPE_sum over ``folds`` folds of the skills.
    """

    epochs: int = 5
    select_epochs: bool = True
    folds: int = 5
    lr: float = 1e-3
    batch_size: int = 32
    window: int = 100
    stride: int = 10
    loss: str = "mape"
    seed: int = 0


def finetune(estimator: EnergyEstimator, df: pd.DataFrame,
             cfg: FinetuneConfig | None = None) -> EnergyEstimator:
    """A copy of ``estimator`` whose decoder is fitted to every skill in ``df`` (any split).

    The encoder's weights are bit-identical to the original's; ``estimator`` is not changed.
    """
    cfg = cfg or FinetuneConfig()
    skills = frame_arrays(df, estimator.static_inputs, with_label=True)
    if not skills:
        raise UserError("fine-tuning needs at least one skill")
    curve = None
    epochs = cfg.epochs
    if cfg.select_epochs and len(skills) >= cfg.folds >= 2:
        curve = cross_validated_error(estimator, skills, cfg)
        epochs = int(np.argmin(curve))   # the first of equals: fewer epochs
    model = _fit_decoder(estimator, skills, cfg, epochs)
    info = dict(estimator.info, finetune={"skills": [s.skill_id for s in skills],
                                          "epochs": epochs, "max_epochs": cfg.epochs,
                                          "cv_mape_sum": curve, "lr": cfg.lr, "loss": cfg.loss})
    return EnergyEstimator(model.eval(), estimator.scaler, estimator.static_inputs,
                           estimator.dt_s, info, estimator.precision)


def cross_validated_error(estimator: EnergyEstimator, skills: list[SkillArrays],
                          cfg: FinetuneConfig) -> list[float]:
    """Mean held-out MAPE_sum (%) after 0, 1, ..., ``cfg.epochs`` epochs, over ``cfg.folds`` folds."""
    folds = np.array_split(np.random.default_rng(cfg.seed).permutation(len(skills)), cfg.folds)
    errors = np.zeros((cfg.folds, cfg.epochs + 1))
    for f, held in enumerate(folds):
        held_set = set(held.tolist())
        fit = [s for i, s in enumerate(skills) if i not in held_set]
        check = [skills[i] for i in held]

        def score(model, epoch, f=f, check=check):
            est = EnergyEstimator(model.eval(), estimator.scaler, estimator.static_inputs,
                                  estimator.dt_s)
            errors[f, epoch] = np.mean([
                mape_sum_pct(energy_from_power(p, s.time_s)[-1], energy_from_power(s.power_w, s.time_s)[-1])
                for p, s in zip(est._predict(check, cfg.batch_size), check)])

        _fit_decoder(estimator, fit, cfg, cfg.epochs, after_epoch=score)
    return errors.mean(axis=0).tolist()


def _fit_decoder(estimator: EnergyEstimator, skills: list[SkillArrays], cfg: FinetuneConfig,
                 epochs: int, after_epoch=None) -> torch.nn.Module:
    """A copy of the network whose decoder is fitted ``epochs`` epochs on ``skills``;
    ``after_epoch(model, epoch)`` is called after 0, 1, ..., ``epochs`` epochs."""
    scaler, device = estimator.scaler, estimator.device
    windows = training_windows(encode_skills(skills, scaler), cfg.window, cfg.stride,
                               estimator.model.cfg)
    model = copy.deepcopy(estimator.model).to(device)
    model.encoder.requires_grad_(False)
    torch.manual_seed(cfg.seed)
    shuffle = torch.Generator().manual_seed(cfg.seed)
    optimizer = torch.optim.Adam(model.decoder.parameters(), lr=cfg.lr)
    if after_epoch is not None:
        after_epoch(model, 0)
    for epoch in range(1, epochs + 1):
        model.encoder.eval()   # no dropout in the frozen features
        model.decoder.train()
        train_epoch(model, optimizer, windows.batches(cfg.batch_size, shuffle), cfg.loss, scaler,
                    device)
        if after_epoch is not None:
            after_epoch(model, epoch)
    model.requires_grad_(True)
    return model


def pick_skills(df: pd.DataFrame, k: int, seed: int = 0) -> list[str]:
    """``k`` skill ids of ``df`` drawn without replacement (seeded), in order of appearance."""
    ids = pd.unique(df["skill_id"])
    if not 0 < k < len(ids):
        raise UserError(f"cannot fine-tune on {k} of {len(ids)} skills and evaluate on the rest")
    chosen = set(np.random.default_rng(seed).choice(len(ids), size=k, replace=False).tolist())
    return [str(s) for i, s in enumerate(ids) if i in chosen]
