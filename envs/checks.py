"""What every tmskills environment checks of what it is given: constructor arguments, reset
options, the episode's state and the action.

``tmskills/Wiping-v0`` and the task environments built on it (:mod:`tmskills.tasks`) share
these, so they refuse the same mistakes with the same words: a bad argument or option is a
``ValueError`` (:class:`tmskills.errors.UserError`) naming it, an unknown option too, an
options object that is not a dict a ``TypeError``, and a step outside an episode
``gymnasium.error.ResetNeeded``.
"""

from __future__ import annotations

import numbers
import os
import warnings

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from tmskills.errors import UserError
from tmskills.limits import check_int, check_range


def real_arg(
    name: str,
    value,
    low: float | None,
    high: float | None,
    *,
    low_open: bool = False,
    unit: str = "",
    allow_inf: bool = False,
) -> float:
    """A constructor argument as a float: a real number (not a bool or a string) in range.

    ``ValueError`` (:class:`tmskills.errors.UserError`) naming the argument otherwise;
    ``allow_inf`` lets +inf through (a time limit that never triggers).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise UserError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    if allow_inf and value == np.inf:
        return float(value)
    return check_range(name, value, low, None if high is None else high, low_open=low_open, unit=unit)


def int_arg(name: str, value, low: int, high: int) -> int:
    """A whole-number constructor argument in [low, high] (``ValueError`` naming it otherwise)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise UserError(f"{name} must be a whole number, got {type(value).__name__} {value!r}")
    return check_int(name, int(value), low, high)


def pair_arg(name: str, value, low: float, high: float, unit: str) -> tuple[float, float]:
    """A (lo, hi) range argument with low <= lo < hi <= high (``ValueError`` naming it)."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a pair (low, high), got {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and low <= lo < hi <= high):
        raise UserError(f"{name} must satisfy {low:g} <= low < high <= {high:g} {unit}, got {value!r}")
    return lo, hi


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


# "human" is listed only where a window can open: Gymnasium's check_env renders every listed
# mode, and would fail on a headless machine (made there directly, "human" is refused in one
# line; through gym.make, Gymnasium's HumanRendering wrapper takes it and needs pygame).
RENDER_MODES = ("rgb_array", "depth_array") + (("human",) if has_display() else ())


def render_mode_arg(render_mode):
    """``render_mode``: None, "rgb_array" (RGB frames), "depth_array" (metres along each pixel's
    ray) or "human" (MuJoCo's viewer window; refused in one line where there is no display,
    before anything is built, instead of failing at the first frame)."""
    if render_mode is not None and render_mode not in RENDER_MODES + ("human",):
        raise UserError(f"render_mode must be None or one of {', '.join(map(repr, RENDER_MODES))}, got {render_mode!r}")
    if render_mode == "human" and not has_display():
        raise UserError(
            "render_mode='human' needs a display (DISPLAY is not set): render "
            "'rgb_array' frames (MUJOCO_GL=egl) and record them with "
            "gymnasium.wrappers.RecordVideo"
        )
    return render_mode


def check_seed(seed) -> int | None:
    """``reset``'s seed as Gymnasium's seeding takes it: None or a Python int >= 0. A numpy
    integer (``np.int64(3)``, what arrays of seeds hold) is converted; anything else is refused.
    Called before the reset changes anything: Gymnasium's own refusal of a numpy integer came
    after the options (a new skill) were in, and left a broken episode behind."""
    if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral) or seed < 0):
        raise UserError(f"seed must be None or a whole number >= 0, got {seed!r}")
    return None if seed is None else int(seed)


def warn_if_cut(env_id: str, steps: int, what: str) -> None:
    """Say so when ``gym.make``'s ``TimeLimit`` (the ``max_episode_steps`` ``env_id`` is
    registered with) would end an episode of ``steps`` steps before the environment does: an
    episode cut short without a word passes for a complete one. The environment cannot see the
    wrapper, so a ``max_episode_steps`` given to ``gym.make`` cannot silence it; made
    directly, there is no limit to warn of."""
    limit = getattr(gymnasium.registry.get(env_id), "max_episode_steps", None)
    if limit is not None and steps > limit:
        warnings.warn(
            f"{what} is {steps} steps, more than the {limit} that {env_id} is registered "
            f"with: made with gym.make, pass max_episode_steps={steps} too, or its "
            f"TimeLimit truncates every episode at step {limit}",
            stacklevel=3,
        )


def reset_options(options, allowed: tuple[str, ...]) -> dict:
    """``reset``'s ``options`` as a dict, refusing anything but a dict or None and unknown keys."""
    if options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    unknown = sorted(set(options or {}) - set(allowed))
    if unknown:
        raise ValueError(f"unknown reset options {unknown}; use {', '.join(map(repr, allowed))}")
    return dict(options or {})


class EpisodeGuard:
    """Where an environment is in its episode: it refuses a step before the first reset or
    after the episode ended (``ResetNeeded``), as Gymnasium's API asks."""

    NOT_STARTED, RUNNING, ENDED = "not started", "running", "ended"

    def __init__(self):
        self.state = self.NOT_STARTED

    def started(self) -> None:
        self.state = self.RUNNING

    def ended(self) -> None:
        self.state = self.ENDED

    def check(self, call: str = "step") -> None:
        """Refuse ``call`` outside an episode."""
        self.check_started(call)
        if self.state == self.ENDED:
            raise ResetNeeded("the episode has ended (terminated or truncated); call reset() before stepping again")

    def check_started(self, call: str) -> None:
        """Refuse ``call`` before the first reset (after the end it may go on)."""
        if self.state == self.NOT_STARTED:
            raise ResetNeeded(f"call reset() before {call}()")


def check_action(action, space: spaces.Box) -> np.ndarray:
    """The action as float64, clipped to ``space``; ``ValueError`` for a wrong shape or NaN."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("action contains NaN or inf")
    # np.clip's result, without its Python-level dispatch (a few microseconds a step).
    return np.minimum(np.maximum(a, space.low), space.high)
