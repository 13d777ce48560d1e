"""What the task environments share: the episode guard, action checks, the reward's terms."""

from __future__ import annotations

import numpy as np
from gymnasium.error import ResetNeeded

from tmskills.errors import UserError


class EpisodeGuard:
    """Refuses a step before the first reset or after the episode ended (``ResetNeeded``)."""

    def __init__(self):
        self.state = "not started"

    def started(self) -> None:
        self.state = "running"

    def ended(self) -> None:
        self.state = "ended"

    def check(self) -> None:
        if self.state == "not started":
            raise ResetNeeded("call reset() before step()")
        if self.state == "ended":
            raise ResetNeeded("the episode has ended (terminated or truncated); call reset() "
                              "before stepping again")


def check_action(action, shape: tuple[int, ...]) -> np.ndarray:
    """The action as float64, clipped to [-1, 1]; ``ValueError`` for a wrong shape or NaN."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("action contains NaN or inf")
    return np.clip(a, -1.0, 1.0)


def unit_to_range(a: float, low: float, high: float) -> float:
    """[-1, 1] -> [low, high], linearly (-1 -> low, 0 -> the middle, 1 -> high)."""
    return low + 0.5 * (float(a) + 1.0) * (high - low)


def range_to_unit(x: float, low: float, high: float) -> float:
    """The inverse of :func:`unit_to_range`, clipped to [-1, 1]."""
    return float(np.clip(2.0 * (float(x) - low) / (high - low) - 1.0, -1.0, 1.0))


def reward_total(terms: dict[str, float]) -> float:
    """The step's reward: the sum of its ``reward_*`` terms (each also in ``info``)."""
    return float(sum(terms.values()))


def pair_arg(name: str, value, low: float, high: float, unit: str) -> tuple[float, float]:
    """A (lo, hi) range argument with low <= lo < hi <= high (``ValueError`` naming it)."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a pair (low, high), got {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and low <= lo < hi <= high):
        raise UserError(f"{name} must satisfy {low:g} <= low < high <= {high:g} {unit}, got {value!r}")
    return lo, hi
