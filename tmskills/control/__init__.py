"""Unified force-impedance control and the energy tank."""

from tmskills.control.controller import PeriodStats, Ticks, UficController
from tmskills.control.ufic import UficGains
from tmskills.control.watch import ContactWatch

__all__ = ["ContactWatch", "PeriodStats", "Ticks", "UficController", "UficGains"]
