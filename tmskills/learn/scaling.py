"""Preprocessing as in the paper: labels ``log(y + 3)`` then standardised; inputs standardised.

The shift of 3 W keeps the logarithm defined for the small negative powers a tank sees
when the robot gives energy back (about -0.1 W), and the log compresses the rare peaks.
All statistics come from the training split and travel inside the checkpoint.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from tmskills.errors import UserError

POWER_SHIFT_W = 3.0
MIN_SHIFTED_W = 1e-3  # floor of y + 3: keeps the log and a relative error finite (training refuses labels below it)
_MIN_STD = 1e-8  # a constant input (e.g. the tool axis on a flat table) is centred, not scaled


def log_shift(power_w):
    """``log(y + 3)``; works on numpy arrays and torch tensors alike."""
    lib = torch if isinstance(power_w, torch.Tensor) else np
    return lib.log(power_w + POWER_SHIFT_W)


def unlog_shift(logged):
    """Inverse of :func:`log_shift`: ``exp(l) - 3`` (W)."""
    lib = torch if isinstance(logged, torch.Tensor) else np
    return lib.exp(logged) - POWER_SHIFT_W


def _check_statistics(name: str, values, positive: bool) -> None:
    ok = [
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (v > 0 or not positive)
        for v in values
    ]
    if not all(ok):
        i = ok.index(False)
        need = "a finite number > 0" if positive else "a finite number"
        raise UserError(f"scaler {name}{f'[{i}]' if len(values) > 1 else ''} is {values[i]!r}; it must be {need}")


def _mean_std(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=np.float64)
    std = x.std(axis=0)
    return x.mean(axis=0), np.where(std < _MIN_STD, 1.0, std)


@dataclass
class Scaler:
    """Standardisation statistics: per input feature, per static input, and for the label."""

    feature_mean: list[float]
    feature_std: list[float]
    static_mean: list[float]
    static_std: list[float]
    label_mean: float  # of log(y + 3)
    label_std: float

    def __post_init__(self):
        """Refuse statistics no prediction survives (a checkpoint edited or from elsewhere):
        equal lengths of means and deviations, every value finite, every deviation > 0 (a
        deviation of 0 or NaN makes every prediction NaN)."""
        for name in ("feature", "static"):
            mean, std = getattr(self, f"{name}_mean"), getattr(self, f"{name}_std")
            if not (isinstance(mean, list) and isinstance(std, list) and len(mean) == len(std)):
                raise UserError(f"scaler {name}_mean and {name}_std must be lists of equal length")
            _check_statistics(f"{name}_mean", mean, positive=False)
            _check_statistics(f"{name}_std", std, positive=True)
        _check_statistics("label_mean", [self.label_mean], positive=False)
        _check_statistics("label_std", [self.label_std], positive=True)
        # float32 copies for the hot path (the lists are what the checkpoint stores)
        self._f = (np.asarray(self.feature_mean, np.float32), np.asarray(self.feature_std, np.float32))
        self._s = (np.asarray(self.static_mean, np.float32), np.asarray(self.static_std, np.float32))

    @classmethod
    def fit(cls, features: np.ndarray, static: np.ndarray, power_w: np.ndarray) -> Scaler:
        """Statistics over all training rows: features (R, F), static (R, S), power (R,)."""
        fm, fs = _mean_std(features)
        sm, ss = _mean_std(static)
        lm, ls = _mean_std(log_shift(np.asarray(power_w, dtype=np.float64)))
        return cls(fm.tolist(), fs.tolist(), sm.tolist(), ss.tolist(), float(lm), float(ls))

    def features(self, x: np.ndarray) -> np.ndarray:
        mean, std = self._f
        return ((x - mean) / std).astype(np.float32, copy=False)

    def static(self, s: np.ndarray) -> np.ndarray:
        mean, std = self._s
        return ((s - mean) / std).astype(np.float32, copy=False)

    def encode(self, power_w):
        """Label the network is trained on: ``(log(y + 3) - mean) / std``."""
        return (log_shift(power_w) - self.label_mean) / self.label_std

    def decode(self, encoded):
        """Power (W) from the network's output; ``decode(encode(y)) == y`` for y > -3 W."""
        return unlog_shift(encoded * self.label_std + self.label_mean)

    def decode_shifted(self, encoded):
        """The shifted power ``y + 3`` (W) from the network's output, without the subtraction."""
        lib = torch if isinstance(encoded, torch.Tensor) else np
        return lib.exp(encoded * self.label_std + self.label_mean)

    def to_dict(self) -> dict:
        return asdict(self)
