"""Wiped surfaces as data: a height function over a rectangle, placed by a pose.

A new surface needs no code in the environment: describe its local height
``z = height(x, y)`` (m) over ``size_m``, where it sits (``center_m``), and how it is
tilted, and register it. The scene compiles flat surfaces to a box and curved ones
to a MuJoCo height field sampled at ``grid_m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from tmskills.errors import UserError

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def flat(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.zeros(np.broadcast(x, y).shape)


def door_panel(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth freeform patch like a car-door panel: a crowned bulge on a gentle saddle.

    About 4 cm of relief over 0.4 x 0.4 m, slopes below ~15 degrees.
    """
    bulge = 0.025 * np.exp(-(x ** 2 / (2 * 0.10 ** 2) + (y - 0.03) ** 2 / (2 * 0.13 ** 2)))
    saddle = 0.012 * ((y / 0.2) ** 2 - (x / 0.2) ** 2)
    return bulge + saddle


@dataclass(frozen=True)
class Surface:
    """One wiped surface. Lengths in m, angles in rad, frames: world = robot base.

    The local frame has its origin at ``center_m`` (the patch centre at height 0),
    x pointing away from the robot, and is rotated by ``tilt_rad`` about world x
    (so an inclined surface rises from the robot's right to its left).
    """

    name: str
    height: HeightFn = flat
    size_m: tuple[float, float] = (0.4, 0.4)
    center_m: tuple[float, float, float] = (0.52, 0.0, 0.30)
    tilt_rad: float = 0.0
    grid_m: float = 0.0125
    is_flat: bool = False
    # Contact-loss experiments: the surface ends at local y = ``end_y_m`` (None: it does not),
    # and a rigid board lies ``board_drop_m`` below the surface plane (None: no board).
    end_y_m: float | None = None
    board_drop_m: float | None = None

    @property
    def rotation(self) -> np.ndarray:
        """Local-to-world rotation (3x3)."""
        c, s = np.cos(self.tilt_rad), np.sin(self.tilt_rad)
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])

    def local_to_world(self, points_local: np.ndarray) -> np.ndarray:
        return np.asarray(points_local) @ self.rotation.T + np.asarray(self.center_m)

    def world_to_local(self, points_world: np.ndarray) -> np.ndarray:
        return (np.asarray(points_world) - np.asarray(self.center_m)) @ self.rotation

    def surface_point(self, x_local, y_local) -> np.ndarray:
        """World point of the surface above local (x, y) -- ground truth, not for planning."""
        x, y = np.broadcast_arrays(np.asarray(x_local, float), np.asarray(y_local, float))
        return self.local_to_world(np.stack([x, y, self.height(x, y)], axis=-1))

    def height_grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample heights on the compile grid: (xs, ys, z[len(ys), len(xs)])."""
        nx = int(round(self.size_m[0] / self.grid_m)) + 1
        ny = int(round(self.size_m[1] / self.grid_m)) + 1
        xs = np.linspace(-self.size_m[0] / 2, self.size_m[0] / 2, nx)
        ys = np.linspace(-self.size_m[1] / 2, self.size_m[1] / 2, ny)
        gx, gy = np.meshgrid(xs, ys)
        return xs, ys, self.height(gx, gy)


SURFACES: dict[str, Surface] = {}


def register_surface(surface: Surface) -> Surface:
    """Make ``surface`` available by name to the environment and the command line."""
    SURFACES[surface.name] = surface
    return surface


def get_surface(name_or_surface: str | Surface) -> Surface:
    if isinstance(name_or_surface, Surface):
        return name_or_surface
    try:
        return SURFACES[name_or_surface]
    except KeyError:
        raise UserError(f"unknown surface {name_or_surface!r}; known: {sorted(SURFACES)}") from None


register_surface(Surface("planar", is_flat=True))
register_surface(Surface("inclined", tilt_rad=np.deg2rad(15.0), is_flat=True))
register_surface(Surface("curved", height=door_panel))
# The planar patch with its right half gone and a rigid board 12 cm below: a left-to-right
# wipe planned on "planar" loses contact at y = 0 (the paper's contact-loss experiment).
register_surface(Surface("planar_dropoff", is_flat=True, end_y_m=0.0, board_drop_m=0.12))
