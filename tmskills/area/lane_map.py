"""The energy heat map of straight strokes along u and along v: what the area planner queries.

An :class:`tmskills.learn.heatmap.EnergyMap` whose "patterns" are strokes, one per direction
and speed (:func:`lane_key`, e.g. ``"lane_v@0.050"``): at each grid point the predicted energy
(J) of a ``LANE_MAP_LENGTH_M`` straight wipe along +u (or +v) at that speed starting there
(along -u / -v where +u would leave the patch), timed as every planned skill is
(:func:`tmskills.skills.planner.skill_from_path`: approach, min-jerk speed-up and slow-down).
The planner prices a lane of length L through point p as ``energy_at(p) * L /
LANE_MAP_LENGTH_M``: a query, not a model call. Several speeds let it trade time for energy:
the damping feed-forward the tank pays grows with speed, so a slower stroke costs less per
metre and takes longer. The estimator is run
once here, on all grid points in batches; ``EnergyMap.save``/``load`` keep the result.
"""

from __future__ import annotations

import numpy as np

from tmskills.learn.heatmap import EnergyMap
from tmskills.skills.patterns import MARGIN_M, PATH_STEP_M, PatternPath
from tmskills.skills.planner import skill_from_path
from tmskills.skills.surface_model import scanned_surface

LANE_MAP_LENGTH_M = 0.10
SPEEDS_M_S = (0.03, 0.05)


def lane_key(axis: str, speed_m_s: float) -> str:
    """The map's name for strokes along ``axis`` ("u" or "v") at ``speed_m_s``."""
    return f"lane_{axis}@{speed_m_s:.3f}"


def map_speeds(energy_map) -> tuple[float, ...]:
    """The stroke speeds a map was built for."""
    return tuple(energy_map.settings.get("speeds_m_s", ()))


def lane_path(start_uv, axis: int, length_m: float, sign: float = 1.0) -> PatternPath:
    """A straight path from ``start_uv`` along +/- axis (0: u, 1: v), at ``PATH_STEP_M`` spacing."""
    s = np.append(np.arange(0.0, length_m, PATH_STEP_M), length_m)
    uv = np.repeat(np.asarray(start_uv, float)[None], len(s), axis=0)
    uv[:, axis] += sign * s
    return PatternPath("line", uv, float(length_m), {"axis": "uv"[axis], "sign": float(sign)})


def build_lane_map(
    estimator,
    surface_name: str,
    grid: tuple[int, int] = (8, 8),
    *,
    force_n: float = 5.0,
    speeds_m_s=SPEEDS_M_S,
    friction: float = 0.4,
    batch_size: int = 64,
    model=None,
) -> EnergyMap:
    """Predict the strokes' energy at every grid point of the scanned surface (one batch run).
    ``model``: the fitted surface to plan the strokes on (default the scan's; a job passes the
    one fitted to the surface's own points, :mod:`tmskills.area.scan_view`, so a stroke over a
    hole is priced as the surface around it, not as a dive into it)."""
    model = scanned_surface(surface_name) if model is None else model
    (u0, u1), (v0, v1) = model.extent_uv
    lo = np.array([u0 + MARGIN_M, v0 + MARGIN_M])
    hi = np.array([u1 - MARGIN_M, v1 - MARGIN_M])
    u, v = np.linspace(lo[0], hi[0], grid[0]), np.linspace(lo[1], hi[1], grid[1])
    skills, owner = [], []
    for speed in speeds_m_s:
        for axis in (0, 1):
            for i, j in np.ndindex(len(u), len(v)):
                start = np.array([u[i], v[j]])
                sign = 1.0 if start[axis] + LANE_MAP_LENGTH_M <= hi[axis] else -1.0
                path = lane_path(start, axis, LANE_MAP_LENGTH_M, sign)
                skills.append(
                    skill_from_path(model, path, force_n, speed, meta={"surface": surface_name, "friction": friction})
                )
                owner.append((lane_key("uv"[axis], speed), i, j))
    _, totals = estimator.predict_energy(skills, batch_size)
    energy = {key: np.zeros((len(u), len(v))) for key in {o[0] for o in owner}}
    for (key, i, j), e in zip(owner, totals):
        energy[key][i, j] = e
    settings = {
        "force_n": force_n,
        "speeds_m_s": [float(x) for x in speeds_m_s],
        "length_m": LANE_MAP_LENGTH_M,
        "friction": friction,
        "kind": "lanes",
    }
    return EnergyMap(surface_name, u, v, energy, model.origin_m.copy(), model.axes.copy(), settings)
