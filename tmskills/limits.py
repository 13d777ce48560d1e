"""The fixed rates and the limits every skill, command and environment is checked against.

One home for each number, so a command-line flag, a config file, a CSV skill and a planner
call refuse the same values; and one check, :func:`check_range`, that refuses NaN too (a
plain ``lo <= x <= hi`` lets NaN through as False only where it is written the right way).
"""

from __future__ import annotations

import math

from tmskills.errors import UserError

PHYSICS_TICK_S = 0.001  # one physics and UFIC tick: the model's timestep (1 kHz)
CONTROL_PERIOD_S = 0.01  # one environment step; skills are sampled at this period
FORCE_N = (0.0, 50.0)  # desired normal force f_d: well inside the pad's spring travel
SPEED_M_S = (0.0, 0.5)  # wiping speed, above 0 (a skill must move); Panda limit 1.7 m/s
WIPE_DURATION_S = (1.0, 120.0)  # at least the planner's minimum-jerk speed-up and slow-down
MAX_INJECT_J = 1.0  # the most one control step may inject into the tank
EPISODE_S = 30.0  # the simulator's episode (tmskills/Wiping-v0: 3,000 steps)
TANK_ENERGY_J = (0.0, 1e6)  # a tank's energy: 200 J is ample for any wipe, and the tank's
# sums overflow to inf near 1e308 J
MARGIN_MAX = 10.0  # an energy margin above +1000 % budgets no skill: a calibration,
# or a model, that needs more is broken
# Counts a typo can make astronomical: a run past them would take days before it said a word.
MAX_EPOCHS = 1000  # training and fine-tuning epochs (the recipes: 20-30)
MAX_SKILLS = 100_000  # skills one collection plans (the default dataset: 2,880)
SEED_MAX = 2**31 - 1  # seeds of planned skills (numpy's seed sequences take no sign)


def check_range(
    name: str,
    value,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> float:
    """``value`` as a float if it is finite and within the bounds, else :class:`UserError`.

    ``low``/``high`` of None leave that side open-ended; ``low_open``/``high_open`` exclude
    the bound itself. The message names ``name`` (a flag or a setting) and the range.
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a number, got {value!r}") from None
    too_low = low is not None and (number <= low if low_open else number < low)
    too_high = high is not None and (number >= high if high_open else number > high)
    if not math.isfinite(number) or too_low or too_high:
        lo = "(-inf" if low is None else f"{'(' if low_open else '['}{low:g}"
        hi = "inf)" if high is None else f"{high:g}{')' if high_open else ']'}"
        raise UserError(f"{name} must be a finite number in {lo}, {hi}{' ' + unit if unit else ''}, got {value!r}")
    return number


def check_int(name: str, value, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an int within [low, high] (None: open-ended), else :class:`UserError`."""
    whole = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    if isinstance(value, bool) or not whole:
        raise UserError(f"{name} must be a whole number, got {value!r}")
    number = int(value)
    if (low is not None and number < low) or (high is not None and number > high):
        span = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
        raise UserError(f"{name} must be a whole number in {span}, got {number}")
    return number
