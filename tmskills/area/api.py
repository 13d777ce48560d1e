"""The Python entry to area wiping: a job from a trained model, a surface and limits."""

from __future__ import annotations

from pathlib import Path

from tmskills.area.job import AreaJob
from tmskills.area.lane_map import build_lane_map
from tmskills.area.limits import JobLimits
from tmskills.area.planner import PlanSettings
from tmskills.area.region import Region
from tmskills.learn.heatmap import EnergyMap
from tmskills.skills.surface_model import scanned_surface


def lane_map_for(estimator, surface: str, path=None, grid=(8, 8), **options) -> EnergyMap:
    """The stroke heat map of ``surface``: loaded from ``path`` if it is there, else built
    (one batched estimator run) and saved there."""
    if path is not None and Path(path).exists():
        emap = EnergyMap.load(path)
        if emap.surface == surface and emap.settings.get("kind") == "lanes":
            return emap
    emap = build_lane_map(estimator, surface, grid, **options)
    if path is not None:
        emap.save(path)
    return emap


def area_job(model_path, surface: str, *, plan_on: str | None = None, region: str | Region = "all",
             energy_j: float = float("inf"), time_s: float = float("inf"), recover: bool = True,
             map_path=None, settings: PlanSettings | None = None, friction: float = 0.4,
             video_every: int = 0) -> AreaJob:
    """A job wiping ``region`` of ``surface`` with the estimator of ``model_path`` (its
    calibration, if it has one, sets the margin), planned on the scan of ``plan_on``
    (default: ``surface`` itself; name an ordinary surface to leave the defect unseen)."""
    from tmskills.learn.evaluate import load_estimator
    from tmskills.learn.checkpoint import model_file
    from tmskills.morph.calibration import load_calibration

    from tmskills.cell.surfaces import get_surface

    get_surface(surface)   # an unknown name fails here, before anything is loaded
    plan_on = plan_on or surface
    limits = JobLimits(energy_j, time_s)
    model = scanned_surface(plan_on)
    if isinstance(region, str):
        region = Region.parse(region, model.extent_uv)
    estimator = load_estimator(model_path)
    calibration = load_calibration(model_file(model_path))
    settings = settings or PlanSettings()
    emap = lane_map_for(estimator, plan_on, map_path, force_n=settings.force_n, friction=friction)
    return AreaJob(surface, model, emap, estimator.predict_power, region, limits=limits,
                   settings=settings, calibration=calibration, friction=friction, recover=recover,
                   video_every=video_every)
