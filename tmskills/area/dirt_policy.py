"""A scripted ``WipeDirt`` baseline that plans from the dirt map: the area planner on the dirt.

At reset it reads the observation's coarse dirt map (10 x 10 blocks), treats the clean
blocks as already wiped, and plans strokes over the dirty ones with
:func:`tmskills.area.planner.plan_area` (a flat stroke map: on the planar task every place
costs the same, so the choice is of lanes and order, not of place). It then follows the
strokes' waypoints as :class:`tmskills.tasks.policies.ZigzagPolicy` follows its raster (the
same steering, at full speed), pressing ``force_n`` (between strokes too, which cleans on the
way; ``press_between=False``: the task's least force there). Same interface as the task's policies:
``reset(env, obs, info)``, then ``act(obs, info)``.
"""

from __future__ import annotations

import numpy as np

from tmskills.area.coverage import CoverageGrid
from tmskills.area.lane_map import lane_key
from tmskills.area.planner import PlanSettings, plan_area
from tmskills.area.region import Region
from tmskills.learn.heatmap import EnergyMap
from tmskills.skills.patterns import MARGIN_M
from tmskills.tasks.base import range_to_unit
from tmskills.tasks.policies import ZigzagPolicy
from tmskills.tasks.wipe_dirt import MAP_CELLS
from tmskills.tasks.wipe_dirt import OBS_SLICES as DIRT_OBS

SIMPLIFY_M = 0.002  # waypoints: the stroke's corners, within 2 mm of its path


class DirtPlanPolicy(ZigzagPolicy):
    """Strokes over the dirty blocks only, planned at reset (module docstring)."""

    name = "area planner"

    def __init__(
        self, force_n: float = 5.0, lane_spacing_m: float = 0.034, inset_m: float = 0.015, press_between: bool = True
    ):
        super().__init__(force_n, lane_spacing_m, inset_m)
        self.press_between = bool(press_between)

    def reset(self, env, obs, info):
        super().reset(env, obs, info)  # the task's scales, and the zigzag's force
        task = env.unwrapped
        half, edge = self.half, self.half - self.inset
        self.travel_a = (
            self.force_a if self.press_between else range_to_unit(task.force_range_n[0], *task.force_range_n)
        )
        # Pad centres may go up to the zigzag's inset from the square's edge.
        extent = ((-edge - MARGIN_M, edge + MARGIN_M), (-edge - MARGIN_M, edge + MARGIN_M))
        grid = CoverageGrid.over(extent, [Region.rectangle(-half, half, -half, half)])
        blocks = np.asarray(obs[DIRT_OBS["dirt_map"]], float).reshape(MAP_CELLS, MAP_CELLS)
        bi = np.clip(((grid.uu + half) / (2 * half) * MAP_CELLS).astype(int), 0, MAP_CELLS - 1)
        bj = np.clip(((grid.vv + half) / (2 * half) * MAP_CELLS).astype(int), 0, MAP_CELLS - 1)
        grid.covered = blocks[bi, bj] <= 0.0  # clean blocks: nothing to wipe there
        start = obs[DIRT_OBS["pad_xy"]].astype(float) * half
        speed = float(task.speed_max_m_s)
        plan = plan_area(
            grid,
            _flat_map(extent, speed),
            start,
            PlanSettings(spacing_m=self.spacing, speed_m_s=speed, min_stroke_m=0.01),
        )
        points, force = [start], [self.travel_a]
        for stroke in plan.strokes:
            wp = _corners(stroke.path_uv, SIMPLIFY_M)
            points += list(wp)
            force += [self.travel_a] + [self.force_a] * (len(wp) - 1)
        self.waypoints = np.array(points)
        self.forces = np.array(force)
        self.index = 0
        self.plan = plan

    def act(self, obs, info):
        action = super().act(obs, info)
        action[2] = self.forces[min(self.index, len(self.forces) - 1)]
        return action


def _corners(path: np.ndarray, tolerance_m: float) -> np.ndarray:
    """The path's corners (Ramer-Douglas-Peucker): the steering slows at every waypoint, so a
    straight lane must be one segment, not a point per centimetre."""
    keep = np.zeros(len(path), bool)
    keep[[0, -1]] = True
    stack = [(0, len(path) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = path[i], path[j]
        ab = b - a
        n = np.hypot(*ab)
        rel = path[i + 1 : j] - a
        d = np.abs(ab[0] * rel[:, 1] - ab[1] * rel[:, 0]) / n if n > 0 else np.hypot(rel[:, 0], rel[:, 1])
        k = int(np.argmax(d))
        if d[k] > tolerance_m:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return path[keep]


def _flat_map(extent, speed: float) -> EnergyMap:
    (u0, u1), (v0, v1) = extent
    ones = np.ones((2, 2))
    return EnergyMap(
        "planar",
        np.array([u0, u1]),
        np.array([v0, v1]),
        {lane_key("u", speed): ones, lane_key("v", speed): ones},
        np.zeros(3),
        np.eye(3),
        {"length_m": 0.1, "speeds_m_s": [speed]},
    )
