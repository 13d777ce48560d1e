"""What the task environments share beyond the checks of every environment
(:mod:`tmskills.envs.checks`): their normalised actions and the reward's terms."""

from __future__ import annotations

import numpy as np


def unit_to_range(a: float, low: float, high: float) -> float:
    """[-1, 1] -> [low, high], linearly (-1 -> low, 0 -> the middle, 1 -> high)."""
    return low + 0.5 * (float(a) + 1.0) * (high - low)


def range_to_unit(x: float, low: float, high: float) -> float:
    """The inverse of :func:`unit_to_range`, clipped to [-1, 1]."""
    return float(np.clip(2.0 * (float(x) - low) / (high - low) - 1.0, -1.0, 1.0))


def reward_total(terms: dict[str, float]) -> float:
    """The step's reward: the sum of its ``reward_*`` terms (each also in ``info``)."""
    return float(sum(terms.values()))
