"""Unified force-impedance control and the energy tank."""

from tmskills.control.controller import PeriodStats, UficController
from tmskills.control.ufic import UficGains

__all__ = ["PeriodStats", "UficController", "UficGains"]
