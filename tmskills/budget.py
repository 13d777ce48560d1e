"""What a rollout is given to spend: the tank it starts with, and what goes in before each step.

Every way of paying for a skill follows one protocol, :class:`Budget`: the paper's scalar
budgets (:class:`ScalarBudget`), the learned energy schedule
(:class:`tmskills.morph.EnergySchedule`) and any schedule added to the registry of
:mod:`tmskills.morph.budgets`. Whoever runs one drives it the same way -- the executor
(:func:`tmskills.execute.execute_skill`), the safety experiments, the RL wrapper
(:class:`tmskills.morph.ScheduledTank`) and the tank task's baselines
(:mod:`tmskills.tasks.policies`)::

    budget.reset()                                    # a rollout begins
    obs, info = env.reset(options={"tank_energy_j": budget.tank_initial_j,
                                   "contact_watch": budget.contact_watch})
    for k in range(1, len(skill)):                    # info: what step k - 1 did
        action[ACTION_INJECT] = budget.inject_j(k, info)
        obs, reward, terminated, truncated, info = env.step(action)

``inject_j`` is the one call that advances a rollout; a budget's other methods are queries
that change nothing, so they may be asked any number of times (a plot, a test, a bound).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tmskills.control import ContactWatch
from tmskills.errors import UserError


@runtime_checkable
class Budget(Protocol):
    """How a rollout is given its energy (see the module docstring)."""

    @property
    def tank_initial_j(self) -> float:
        """The tank at the rollout's start (J)."""

    @property
    def contact_watch(self) -> ContactWatch | None:
        """The contact watch the environment runs in its 1 kHz loop, or None."""

    def reset(self) -> None:
        """A rollout begins: forget what the last one did."""

    def inject_j(self, k: int, info: dict) -> float:
        """Energy to inject before step ``k`` (J), from ``info`` of step ``k - 1`` (of the
        reset for k = 1); the one call that may change the budget's state."""


@dataclass(frozen=True)
class ScalarBudget:
    """The paper's baselines: the whole budget in the tank at the start, nothing injected."""

    tank_initial_j: float
    contact_watch: ContactWatch | None = None

    def __post_init__(self):
        if not np.isfinite(self.tank_initial_j) or self.tank_initial_j < 0:
            raise UserError(f"energy budget must be finite and >= 0, got {self.tank_initial_j}")
        object.__setattr__(self, "tank_initial_j", float(self.tank_initial_j))

    def reset(self) -> None:
        pass  # nothing to forget: it never changes

    def inject_j(self, k: int, info: dict) -> float:
        return 0.0
