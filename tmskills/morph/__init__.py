"""Tactile-morph execution: a learned energy schedule for the tank, and the safety experiments."""

from tmskills.morph.schedule import Budget, EnergySchedule, scalar_budget, scheduled_budget
from tmskills.morph.wrapper import ScheduledTank

__all__ = ["Budget", "EnergySchedule", "ScheduledTank", "scalar_budget", "scheduled_budget"]
