"""The energy budgets by name: the paper's three scalar baselines and the learned schedule.

:data:`BUDGETS` maps a name to a factory that makes the :class:`tmskills.budget.Budget` of
one rollout from a :class:`Rollout` (the skill, the friction it runs at, the estimator, the
learned schedule's options). The safety experiments run budgets by name (all of them unless
told otherwise); ``ScheduledTank`` and the tank task's ``SchedulePolicy`` take one by name.
A new schedule is a class that follows the protocol and one line in :data:`BUDGETS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from tmskills.budget import Budget, ScalarBudget
from tmskills.errors import UserError
from tmskills.expert import expert_energy_j
from tmskills.morph.schedule import EnergySchedule
from tmskills.skill import Skill

PowerPredictor = Callable[[Skill], np.ndarray]  # skill -> predicted W per control step

LOW_J, HIGH_J = 0.03, 200.0


@dataclass(frozen=True)
class Rollout:
    """What a budget is made from: the skill about to run, the friction it runs at, the
    estimator's ``predict_power`` and the options of :meth:`EnergySchedule.from_power`."""

    skill: Skill
    friction: float
    predict_power: PowerPredictor | None = None
    schedule_options: dict = field(default_factory=dict)

    @cached_property
    def power_w(self) -> np.ndarray:
        """The skill's predicted power (W per control step), predicted once for all budgets."""
        if self.predict_power is None:
            raise UserError("a learned budget needs an estimator's predict_power")
        return self.predict_power(self.skill)


def _learned(rollout: Rollout, **options) -> EnergySchedule:
    return EnergySchedule.from_power(rollout.power_w, rollout.skill.dt_s, **{**rollout.schedule_options, **options})


BUDGETS: dict[str, Callable[[Rollout], Budget]] = {
    "low": lambda rollout: ScalarBudget(LOW_J),
    "high": lambda rollout: ScalarBudget(HIGH_J),
    "expert": lambda rollout: ScalarBudget(expert_energy_j(rollout.skill, rollout.friction)),
    "learned": _learned,
    "learned_no_detector": lambda rollout: _learned(rollout, contact_watch=None),  # the watch's ablation
}


def make_budget(name: str, rollout: Rollout) -> Budget:
    """The budget :data:`BUDGETS` names, for ``rollout``."""
    if name not in BUDGETS:
        raise ValueError(f"unknown budget {name!r}; known: {tuple(BUDGETS)}")
    return BUDGETS[name](rollout)
