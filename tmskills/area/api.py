"""The Python entry to area wiping: a job from a trained model, a surface and limits."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tmskills.area.job import AreaJob
from tmskills.area.lane_map import SPEEDS_M_S, build_lane_map
from tmskills.area.limits import JobLimits
from tmskills.area.planner import PlanSettings
from tmskills.area.region import Region
from tmskills.errors import UserError
from tmskills.learn.heatmap import EnergyMap
from tmskills.skills.surface_model import scanned_surface


def model_digest(model_path) -> str:
    """What a lane map is keyed by: the sha256 of the estimator's checkpoint without its
    calibration (:func:`tmskills.learn.checkpoint.content_digest` of the rest: weights, scalers,
    features). The map is the network's predictions; ``tmskills calibrate`` rewrites the file
    (a new margin) but not them, so a calibrated model keeps its maps."""
    from tmskills.learn.checkpoint import CALIBRATION, content_digest, load_checkpoint, model_file

    ckpt = load_checkpoint(model_file(model_path))
    return content_digest({k: v for k, v in ckpt.items() if k != CALIBRATION})


def read_lane_map(path) -> EnergyMap:
    """A lane map file, or :class:`UserError` naming it (not a readable map)."""
    try:
        emap = EnergyMap.load(path)
    except OSError:
        raise
    except Exception as exc:  # a CSV, a truncated or foreign .npz, JSON that is not a map's
        raise UserError(f"{path} is not a readable heat map ({type(exc).__name__}: {exc})") from None
    return emap


def lane_map_problem(emap: EnergyMap, surface: str, want: dict) -> str | None:
    """Why ``emap`` is not the lane map ``want`` describes (None if it is)."""
    settings = emap.settings if isinstance(emap.settings, dict) else {}
    if settings.get("kind") != "lanes":
        return f"a heat map of {settings.get('kind') or 'random skills'}, not a lane map"
    if emap.surface != surface:
        return f"the lane map of {emap.surface!r}, not of {surface!r}"
    if want.get("model_sha256") and settings.get("model_sha256") != want["model_sha256"]:
        made = settings.get("model_sha256")
        return (
            f"a lane map built with another model (sha256 {made[:12]}...)"
            if made
            else "a lane map that does not record which model built it"
        )
    for key in ("force_n", "friction", "speeds_m_s", "scan_points"):
        if key in want and settings.get(key) != want[key]:
            return f"a lane map built with {key} {settings.get(key)}, not {want[key]}"
    return None


def lane_map_for(
    estimator,
    surface: str,
    path=None,
    grid=(8, 8),
    *,
    model_sha256: str | None = None,
    cache: bool = True,
    note=None,
    **options,
) -> EnergyMap:
    """The stroke heat map of ``surface`` for the estimator whose checkpoint hashes to
    ``model_sha256``: loaded from ``path`` if that holds this map, else built (one batched
    estimator run) and saved there.

    A ``path`` that holds something else -- not a map, a heat map of random skills, another
    surface's lane map, one of another model or settings -- is rebuilt over when it is the
    job's own cache (``cache``; ``note`` is told why), and refused when the user named it:
    a :class:`UserError`, the file left as it is.
    """
    want = {
        "model_sha256": model_sha256,
        "force_n": float(options.get("force_n", 5.0)),
        "friction": float(options.get("friction", 0.4)),
        "speeds_m_s": [float(x) for x in options.get("speeds_m_s", SPEEDS_M_S)],
    }
    if options.get("model") is not None:  # the points the strokes were planned on
        want["scan_points"] = len(options["model"].points_uvw)
    if path is not None and Path(path).exists():
        try:
            emap = read_lane_map(path)
            problem = lane_map_problem(emap, surface, want)
        except UserError as exc:
            if not cache:
                raise UserError(
                    f"--map {exc}; give this surface's lane map (.npz) or a new file to build one"
                ) from None
            problem = "a file that is not a readable map"
        if problem is None:
            return emap
        if not cache:
            raise UserError(
                f"--map {path} holds {problem}; give {surface}'s lane map for this model, "
                f"or a new file name to build one"
            )
        if note is not None:
            note(f"{path} holds {problem}: building the lane map again")
    emap = build_lane_map(estimator, surface, grid, **options)
    if model_sha256:
        emap.settings["model_sha256"] = model_sha256
    if "scan_points" in want:
        emap.settings["scan_points"] = want["scan_points"]
    if path is not None:
        emap.save(path)
    return emap


PLAN_ON_GAP_M = 0.003  # the scan of --plan-on lies this far (median) from the surface: another surface


def check_plan_on(surface: str, plan_on: str, model) -> None:
    """Refuse a plan made on the scan of another surface than the one run: ``--plan-on`` names
    the ordinary surface of a defective one (``planar`` for ``planar_hole``), whose scan is the
    executed surface wherever that is there. One that is not (``curved`` for ``planar``) would
    plan every stroke centimetres into or above it: the job presses through it, with thousands
    of hits, and reports the area wiped. The median is taken where the executed surface is
    there, so a hole or a drop-off does not count, and a sinking surface starts where it was scanned."""
    from tmskills.cell.surfaces import get_surface

    executed = get_surface(surface)
    local = executed.world_to_local(model.points_m)
    there = np.array([executed.covers(x, y) for x, y, _ in local])
    if not there.any():
        raise UserError(f"--plan-on {plan_on}: its scan lies nowhere over {surface}; name {surface}'s ordinary surface")
    gap = float(np.median(np.abs(local[there, 2] - executed.height(local[there, 0], local[there, 1]))))
    if gap > PLAN_ON_GAP_M:
        raise UserError(
            f"--plan-on {plan_on}: its scan lies {1e3 * gap:.0f} mm (median) from {surface}'s surface, "
            f"not the same surface; leave --plan-on out to plan on {surface}'s own scan, or name its "
            f"ordinary surface (planar for planar_hole)"
        )


def area_job(
    model_path,
    surface: str,
    *,
    plan_on: str | None = None,
    region: str | Region = "all",
    energy_j: float = float("inf"),
    time_s: float = float("inf"),
    recover: bool = True,
    map_path=None,
    settings: PlanSettings | None = None,
    friction: float = 0.4,
    video_every: int = 0,
    map_is_cache: bool = False,
    note=None,
) -> AreaJob:
    """A job wiping ``region`` of ``surface`` with the estimator of ``model_path`` (its
    calibration, if it has one, sets the margin), planned on the scan of ``plan_on``
    (default: ``surface`` itself; name an ordinary surface to leave the defect unseen).
    ``map_path``: the lane map to load (or build and save); ``map_is_cache``: it is the job's
    own file, rebuilt over if it holds another map (see :func:`lane_map_for`)."""
    from tmskills.cell.surfaces import get_surface
    from tmskills.learn.checkpoint import model_file
    from tmskills.learn.evaluate import load_estimator
    from tmskills.morph.calibration import load_calibration

    get_surface(surface)  # an unknown name fails here, before anything is loaded
    plan_on = plan_on or surface
    limits = JobLimits(energy_j, time_s)
    model = scanned_surface(plan_on)
    if plan_on != surface:
        check_plan_on(surface, plan_on, model)
    if isinstance(region, str):
        region = Region.parse(region, model.extent_uv)
    _, scan = AreaJob.see(model, [region])  # a region with no surface to press on fails here
    estimator = load_estimator(model_path)
    calibration = load_calibration(model_file(model_path))
    settings = settings or PlanSettings()
    emap = lane_map_for(
        estimator,
        plan_on,
        map_path,
        model_sha256=model_digest(model_path),
        cache=map_is_cache,
        note=note,
        force_n=settings.force_n,
        friction=friction,
        model=scan.model,
    )
    return AreaJob(
        surface,
        model,
        emap,
        estimator.predict_power,
        region,
        limits=limits,
        settings=settings,
        calibration=calibration,
        friction=friction,
        recover=recover,
        video_every=video_every,
    )
