"""The evaluation metrics (paper, Tables "Performance Evaluation on Test Set" and "Zero-Shot").

Every figure is computed per skill, then summarised as mean and standard deviation over
skills (``numpy`` population std, ddof = 0). For one skill with label ``y_k`` (W, the power
the tank paid in step k), prediction ``p_k`` and steps k = 0 .. N-1:

=================  ==========================================================================
key                definition
=================  ==========================================================================
``mse_w2``         mean_k (p_k - y_k)^2, W^2
``mse_encoded``    mean_k (enc(p_k) - enc(y_k))^2 with enc(y) = (log(y + 3) - m) / s, the
                   checkpoint's scaler (the space the network is trained in; dimensionless)
``mape``           100 mean_k |p_k - y_k| / (y_k + 3), %: the training loss ("MAPE of P + 3",
                   :func:`shifted_ape_pct`, which ``tmskills.learn.train`` minimises).
                   Defined at every step, since y + 3 >= 2.9 W; the 3 W shift makes it
                   small next to the raw power (about 0.4 W in a wipe), so read it with
                   ``mape_active``
``mape_active``    100 mean_k |p_k - y_k| / |y_k| over the steps with |y_k| >= 0.05 W
                   (``ACTIVE_THRESHOLD_W``), %: the relative error of the power while it is
                   being drawn; the approach and the rests (|y| near 0, where a relative
                   error explodes) are left out. NaN for a skill without such steps
``mape_sum``       100 |E_pred - E_true| / |E_true|, %, with E = sum_k p_k (t_k - t_{k-1})
                   the energy budget (:func:`tmskills.schema.energy_from_power`)
=================  ==========================================================================

The expert estimate has only a total, so it gets ``mape_sum`` alone.
"""

from __future__ import annotations

import numpy as np
import torch

from tmskills.learn.scaling import MIN_SHIFTED_W, POWER_SHIFT_W, Scaler
from tmskills.schema import energy_from_power

ACTIVE_THRESHOLD_W = 0.05  # about a tenth of a wipe's mean power; the approach lies below it


def shifted_ape_pct(pred_shifted_w, true_shifted_w):
    """Per-step absolute percentage error of the shifted power ``P + 3``, %.

    ``100 |P_hat + 3 - (P + 3)| / (P + 3)``, the denominator floored at ``MIN_SHIFTED_W``: the
    training loss and the ``mape`` metric both. Takes numpy arrays or torch tensors.
    """
    if isinstance(true_shifted_w, torch.Tensor):
        return 100.0 * (pred_shifted_w - true_shifted_w).abs() / true_shifted_w.clamp_min(MIN_SHIFTED_W)
    true_shifted_w = np.asarray(true_shifted_w, float)
    return 100.0 * np.abs(np.asarray(pred_shifted_w) - true_shifted_w) / np.maximum(true_shifted_w, MIN_SHIFTED_W)


def mse_w2(pred_w: np.ndarray, true_w: np.ndarray) -> float:
    """Mean squared error of a power trajectory, W^2."""
    return float(np.mean((np.asarray(pred_w) - np.asarray(true_w)) ** 2))


def mse_encoded(pred_w: np.ndarray, true_w: np.ndarray, scaler: Scaler) -> float:
    """Mean squared error in the network's label space ``(log(y + 3) - mean) / std``."""

    def enc(y):
        return scaler.encode(np.maximum(np.asarray(y, float), MIN_SHIFTED_W - POWER_SHIFT_W))

    return float(np.mean((enc(pred_w) - enc(true_w)) ** 2))


def mape_shifted_pct(pred_w: np.ndarray, true_w: np.ndarray) -> float:
    """MAPE of the 3 W-shifted power, %: the training loss, defined at every step."""
    pred_w, true_w = np.asarray(pred_w, float), np.asarray(true_w, float)
    return float(np.mean(shifted_ape_pct(pred_w + POWER_SHIFT_W, true_w + POWER_SHIFT_W)))


def mape_active_pct(pred_w: np.ndarray, true_w: np.ndarray, threshold_w: float = ACTIVE_THRESHOLD_W) -> float:
    """MAPE of the raw power over the steps with |y| >= ``threshold_w``, %; NaN if none."""
    pred_w, true_w = np.asarray(pred_w, float), np.asarray(true_w, float)
    active = np.abs(true_w) >= threshold_w
    if not active.any():
        return float("nan")
    return float(100.0 * np.mean(np.abs(pred_w[active] - true_w[active]) / np.abs(true_w[active])))


def mape_sum_pct(pred_total_j: float, true_total_j: float) -> float:
    """Relative error of an energy budget, %: |E_pred - E_true| / |E_true|."""
    return float(100.0 * abs(pred_total_j - true_total_j) / abs(true_total_j))


def skill_metrics(pred_w: np.ndarray, true_w: np.ndarray, time_s: np.ndarray, scaler: Scaler) -> dict[str, float]:
    """Every trajectory metric of one skill, plus its true and predicted budgets (J)."""
    true_j = float(energy_from_power(np.asarray(true_w, float), time_s)[-1])
    pred_j = float(energy_from_power(np.asarray(pred_w, float), time_s)[-1])
    return {
        "mse_w2": mse_w2(pred_w, true_w),
        "mse_encoded": mse_encoded(pred_w, true_w, scaler),
        "mape": mape_shifted_pct(pred_w, true_w),
        "mape_active": mape_active_pct(pred_w, true_w),
        "mape_sum": mape_sum_pct(pred_j, true_j),
        "energy_true_j": true_j,
        "energy_pred_j": pred_j,
    }


def mean_std(values) -> dict[str, float]:
    """``{"mean", "std"}`` over skills, ignoring NaN (a skill without active steps)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return {"mean": float("nan"), "std": float("nan")}
    return {"mean": float(v.mean()), "std": float(v.std())}
