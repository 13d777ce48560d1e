"""Tactile-morph execution: a learned energy schedule for the tank, and the safety experiments."""

from tmskills.budget import Budget, ScalarBudget
from tmskills.morph.budgets import BUDGETS, PowerPredictor, Rollout, make_budget
from tmskills.morph.schedule import EnergySchedule
from tmskills.morph.wrapper import ScheduledTank

__all__ = [
    "BUDGETS",
    "Budget",
    "EnergySchedule",
    "PowerPredictor",
    "Rollout",
    "ScalarBudget",
    "ScheduledTank",
    "make_budget",
]
