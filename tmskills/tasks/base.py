"""What the task environments share beyond the checks of every environment
(:mod:`tmskills.envs.checks`): their normalised actions, the reward's terms and the
per-episode randomisation of the simulator's physics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tmskills.envs.checks import pair_arg


def unit_to_range(a: float, low: float, high: float) -> float:
    """[-1, 1] -> [low, high], linearly (-1 -> low, 0 -> the middle, 1 -> high)."""
    return low + 0.5 * (float(a) + 1.0) * (high - low)


def range_to_unit(x: float, low: float, high: float) -> float:
    """The inverse of :func:`unit_to_range`, clipped to [-1, 1]."""
    return float(np.clip(2.0 * (float(x) - low) / (high - low) - 1.0, -1.0, 1.0))


def reward_total(terms: dict[str, float]) -> float:
    """The step's reward: the sum of its ``reward_*`` terms (each also in ``info``)."""
    return float(sum(terms.values()))


def physics_ranges(friction_range, ft_noise_range_n):
    """The checked randomisation ranges (None: that quantity is not randomised)."""
    return (None if friction_range is None else pair_arg("friction_range", friction_range, 0.01, 2.0, ""),
            None if ft_noise_range_n is None else pair_arg("ft_noise_range_n", ft_noise_range_n, 0.0,
                                                             10.0, "N"))


def friction_geoms(sim) -> np.ndarray:
    """The geoms whose friction is the cell's (pad and surface), read when ``sim`` is built."""
    return np.flatnonzero(sim.model.geom_friction[:, 0] == sim.cell.friction)


def draw_physics(rng: np.random.Generator, sim, geoms: np.ndarray, friction: float,
                 friction_range, ft_noise_range_n) -> float:
    """This episode's friction and F/T noise, drawn from ``rng`` into ``sim`` where a range is
    given (nothing is drawn otherwise, so the episodes stay those of a plain environment);
    returns the episode's friction."""
    if friction_range is not None:
        friction = float(rng.uniform(*friction_range))
        sim.model.geom_friction[geoms, 0] = friction
    if ft_noise_range_n is not None:
        sim.ft_noise_n = float(rng.uniform(*ft_noise_range_n))
        # The simulator draws the noise itself: seed it from this episode.
        sim.np_random, _ = gym.utils.seeding.np_random(int(rng.integers(2 ** 63)))
    return friction
