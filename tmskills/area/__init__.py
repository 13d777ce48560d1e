"""Area wiping: plan strokes over a region from the energy heat map, run them as one
continuous job, recover from halts, re-plan and extend (``tmskills wipe-area``; docs/area.md)."""

from tmskills.area import surfaces  # noqa: F401  (registers curved_pocket)
from tmskills.area.coverage import CoverageGrid
from tmskills.area.job import AreaJob
from tmskills.area.limits import JobLimits
from tmskills.area.planner import AreaPlan, PlanSettings, Stroke, plan_area
from tmskills.area.region import Region

__all__ = ["AreaJob", "AreaPlan", "CoverageGrid", "JobLimits", "PlanSettings", "Region", "Stroke", "plan_area"]
