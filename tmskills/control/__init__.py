"""Unified force-impedance control and the energy tank."""

from tmskills.control.controller import PeriodStats, Ticks, UficController
from tmskills.control.ufic import UficGains

__all__ = ["PeriodStats", "Ticks", "UficController", "UficGains"]
