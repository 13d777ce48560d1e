"""A virtual depth sensor above the wiping cell: rays cast with ``mujoco.mj_multiRay`` (no GL).

The planner must see the surface only as a sensor would, so this returns a plain point
cloud (N x 3, world frame, m) with optional Gaussian range noise, nothing else.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from tmskills.cell import robot
from tmskills.cell.scene import Cell, build_cell
from tmskills.cell.surfaces import Surface

# Why 0.9 m and not higher: from above the patch centre at this height every ray meets
# the top of the 15-degree inclined slab before its upward-facing far side wall (that
# wall is seen only by rays steeper than the tilt, i.e. from a sensor higher than ~1 m).
SENSOR_POS_M = (0.52, 0.0, 0.90)
VIEW_SIZE_M = (0.5, 0.5)  # footprint of the ray grid on the plane z = VIEW_Z_M
VIEW_Z_M = 0.30
SCAN_SPACING_M = 0.005  # ray spacing on that plane
_SCAN_GROUP = 5  # the one geom group the rays see: the surface's geoms


def scan_cell(
    cell: Cell,
    *,
    noise_m: float = 0.0,
    seed: int = 0,
    spacing_m: float = SCAN_SPACING_M,
    sensor_pos_m=SENSOR_POS_M,
    view_size_m=VIEW_SIZE_M,
    arm_q=robot.HOME_Q,
) -> np.ndarray:
    """Points where a pinhole depth sensor at ``sensor_pos_m`` sees the cell's surface.

    The arm stands at ``arm_q`` (home: the tool hangs right between sensor and patch),
    but only the surface's geoms are visible (they are moved to their own geom group in
    a copy of the model), so the robot never occludes or pollutes the cloud, as if it had
    been masked out of the depth image. ``noise_m`` is the standard deviation of Gaussian
    noise on each measured range.
    """
    if noise_m < 0 or spacing_m <= 0:
        raise ValueError(f"noise_m must be >= 0 and spacing_m > 0, got {noise_m}, {spacing_m}")
    model = copy.copy(cell.model)
    model.geom_group[:] = 0
    model.geom_group[list(cell.surface_geoms)] = _SCAN_GROUP
    data = mujoco.MjData(model)
    data.qpos[cell.arm_qpos] = arm_q
    mujoco.mj_kinematics(model, data)

    sensor = np.asarray(sensor_pos_m, float)
    nx = int(round(view_size_m[0] / spacing_m)) + 1
    ny = int(round(view_size_m[1] / spacing_m)) + 1
    gx, gy = np.meshgrid(
        sensor[0] + np.linspace(-0.5, 0.5, nx) * view_size_m[0], sensor[1] + np.linspace(-0.5, 0.5, ny) * view_size_m[1]
    )
    targets = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, VIEW_Z_M)], axis=1)
    rays = targets - sensor
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)

    geomgroup = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
    geomgroup[_SCAN_GROUP] = 1
    geom_id = np.full(len(rays), -1, dtype=np.int32)
    dist = np.zeros(len(rays))
    mujoco.mj_multiRay(model, data, sensor, rays.ravel(), geomgroup, True, -1, geom_id, dist, None, len(rays), 5.0)
    hit = geom_id >= 0
    dist = dist[hit]
    if noise_m > 0:
        dist = dist + np.random.default_rng(seed).normal(0.0, noise_m, dist.shape)
    return sensor + dist[:, None] * rays[hit]


def scan_surface(surface: str | Surface, **kwargs) -> np.ndarray:
    """Scan the named surface's cell (friction does not change the geometry)."""
    return scan_cell(build_cell(surface), **kwargs)
