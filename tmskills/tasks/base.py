"""What the task environments share beyond the checks of every environment
(:mod:`tmskills.envs.checks`): their normalised actions, the reward's terms and the
per-episode randomisation of the simulator's physics."""

from __future__ import annotations

import collections
import numbers
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from tmskills.envs.checks import pair_arg
from tmskills.errors import UserError


def unit_to_range(a: float, low: float, high: float) -> float:
    """[-1, 1] -> [low, high], linearly (-1 -> low, 0 -> the middle, 1 -> high)."""
    return low + 0.5 * (float(a) + 1.0) * (high - low)


def range_to_unit(x: float, low: float, high: float) -> float:
    """The inverse of :func:`unit_to_range`, clipped to [-1, 1]."""
    return float(np.clip(2.0 * (float(x) - low) / (high - low) - 1.0, -1.0, 1.0))


def reward_total(terms: dict[str, float]) -> float:
    """The step's reward: the sum of its ``reward_*`` terms (each also in ``info``)."""
    return float(sum(terms.values()))


@dataclass(frozen=True)
class Randomisation:
    """What each episode draws of the world (None: not drawn; the plain task's value stays).

    ``friction_range`` (pad and surface), ``ft_noise_range_n`` (σ of the white noise on the F/T
    normal force the controller reads), ``surface_shift_range_m`` (the surface moved along its
    outward normal from the scan's pose: a skill planned on the scan presses too deep or too
    shallow), ``surface_tilt_range_deg`` (turned about its tilt axis, world x through its
    centre), ``latency_range_steps`` (whole control steps an action waits before it acts:
    0-3 is 0-30 ms). Each is a (low, high) pair, drawn uniformly (the latency as a whole
    number, both ends included), from the episode's ``reset(seed)``.
    """

    friction_range: tuple[float, float] | None = None
    ft_noise_range_n: tuple[float, float] | None = None
    surface_shift_range_m: tuple[float, float] | None = None
    surface_tilt_range_deg: tuple[float, float] | None = None
    latency_range_steps: tuple[int, int] | None = None

    def __post_init__(self):
        checks = {
            "friction_range": (0.01, 2.0, ""),
            "ft_noise_range_n": (0.0, 10.0, "N"),
            "surface_shift_range_m": (-0.02, 0.02, "m"),
            "surface_tilt_range_deg": (-5.0, 5.0, "deg"),
        }
        for name, (low, high, unit) in checks.items():
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, pair_arg(name, value, low, high, unit))
        if self.latency_range_steps is not None:
            object.__setattr__(self, "latency_range_steps", latency_arg(self.latency_range_steps))

    def draw(self, rng: np.random.Generator, sim, geoms: np.ndarray, friction: float) -> dict:
        """This episode's world, drawn from ``rng`` into ``sim`` (the ``WipingEnv`` underneath)
        where a range is given; returns what the episode got (its ``info``): ``friction``,
        ``ft_noise_n``, ``surface_shift_m``, ``surface_tilt_deg``, ``latency_steps``."""
        if self.friction_range is not None:
            friction = float(rng.uniform(*self.friction_range))
            sim.model.geom_friction[geoms, 0] = friction
        if self.ft_noise_range_n is not None:
            sim.ft_noise_n = float(rng.uniform(*self.ft_noise_range_n))
            # The simulator draws the noise itself: seed it from this episode.
            sim.np_random, _ = gym.utils.seeding.np_random(int(rng.integers(2**63)))
        shift = 0.0 if self.surface_shift_range_m is None else float(rng.uniform(*self.surface_shift_range_m))
        tilt = 0.0 if self.surface_tilt_range_deg is None else float(rng.uniform(*self.surface_tilt_range_deg))
        if self.surface_shift_range_m is not None or self.surface_tilt_range_deg is not None:
            sim.place_surface(shift, np.deg2rad(tilt))
        latency = (
            0
            if self.latency_range_steps is None
            else int(rng.integers(self.latency_range_steps[0], self.latency_range_steps[1] + 1))
        )
        return {
            "friction": friction,
            "ft_noise_n": sim.ft_noise_n,
            "surface_shift_m": shift,
            "surface_tilt_deg": tilt,
            "latency_steps": latency,
        }


def latency_arg(value) -> tuple[int, int]:
    """A (low, high) range of whole control steps, 0 <= low <= high <= 10."""
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise UserError(f"latency_range_steps must be a pair (low, high), got {value!r}") from None
    if (
        not all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in (lo, hi))
        or not 0 <= lo <= hi <= 10
    ):
        raise UserError(f"latency_range_steps must be whole steps 0 <= low <= high <= 10, got {value!r}")
    return int(lo), int(hi)


class ActionDelay:
    """Actions act ``steps`` control steps after they are chosen (latency); until the first
    arrives, ``idle`` (the action that changes nothing) acts."""

    def __init__(self):
        self._queue: collections.deque = collections.deque()

    def reset(self, steps: int, idle: np.ndarray) -> None:
        self._queue = collections.deque([np.array(idle)] * steps)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        if not self._queue:
            return action
        self._queue.append(np.array(action))
        return self._queue.popleft()


def friction_geoms(sim) -> np.ndarray:
    """The geoms that carry the cell's friction: the pad and the surface's colliding geoms
    (``surface``, ``surface_i``, a drop-off's ``board``), chosen by name, not by friction value
    (with ``friction=1.0`` the robot's links, at MuJoCo's default 1.0, would be chosen too)."""
    model = sim.model
    surface = model.body("surface").id
    return np.array(
        [
            i
            for i in range(model.ngeom)
            if model.geom(i).name == "pad" or (model.geom_bodyid[i] == surface and model.geom_contype[i] != 0)
        ],
        dtype=int,
    )
