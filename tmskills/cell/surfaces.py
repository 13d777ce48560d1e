"""Wiped surfaces as data: a height function over a rectangle, placed by a pose.

A new surface needs no code in the environment: describe its local height
``z = height(x, y)`` (m) over ``size_m``, where it sits (``center_m``), and how it is
tilted, and register it. The scene compiles surfaces marked ``is_flat`` to a box and every
other one to a MuJoCo height field sampled at ``grid_m`` (``planar_hfield``: a flat one).

Surfaces that make the pad lose contact, for the safety experiments (flat ones only):
``end_y_m`` (the patch ends there), ``hole_m`` (a rectangle of the patch is missing),
``board_drop_m`` (a rigid board under the patch) and ``drop`` (the whole patch is lowered
at a given time: a mocap body the environment moves, :class:`SurfaceDrop`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tmskills.cell import libm, linalg
from tmskills.errors import UserError

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def flat(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.zeros(np.broadcast(x, y).shape)


def door_panel(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth freeform patch like a car-door panel: a crowned bulge on a gentle saddle.

    About 4 cm of relief over 0.4 x 0.4 m, slopes below ~15 degrees. The heights become the
    height field's data, so ``exp`` is the C library's (:mod:`tmskills.cell.libm`): numpy's
    differs in the last bit on AVX-512 CPUs.
    """
    bulge = 0.025 * libm.exp(-(x**2 / (2 * 0.10**2) + (y - 0.03) ** 2 / (2 * 0.13**2)))
    saddle = 0.012 * ((y / 0.2) ** 2 - (x / 0.2) ** 2)
    return bulge + saddle


@dataclass(frozen=True)
class SurfaceDrop:
    """The surface moves away: lowered by ``depth_m`` along its normal, at constant speed, from
    ``at_s`` (time since the episode's start) over ``duration_s``; it then stays there.

    The environment moves it at the start of each control step (10 ms), so the surface goes
    down in steps of ``depth_m * 0.01 / duration_s``.
    """

    at_s: float
    depth_m: float
    duration_s: float = 0.1

    def __post_init__(self):
        if not (
            np.isfinite(self.at_s)
            and self.at_s >= 0
            and np.isfinite(self.depth_m)
            and self.depth_m > 0
            and np.isfinite(self.duration_s)
            and self.duration_s > 0
        ):
            raise ValueError(f"SurfaceDrop needs at_s >= 0, depth_m > 0 and duration_s > 0, got {self}")

    def offset_m(self, t_s: float) -> float:
        """How far below its place the surface is at ``t_s`` (m, >= 0)."""
        return float(self.depth_m * np.clip((t_s - self.at_s) / self.duration_s, 0.0, 1.0))


@dataclass(frozen=True)
class Surface:
    """One wiped surface. Lengths in m, angles in rad, frames: world = robot base.

    The local frame has its origin at ``center_m`` (the patch centre at height 0),
    x pointing away from the robot, and is rotated by ``tilt_rad`` about world x
    (so an inclined surface rises from the robot's right to its left), or, with
    ``tilt_axis_rad`` != 0, about the horizontal axis that far from world x (towards +y).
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
    # A missing rectangle of the patch, local (x0, x1, y0, y1) in m (None: no hole); with a
    # board, the hole is a pocket whose walls go down to the board.
    hole_m: tuple[float, float, float, float] | None = None
    # The patch is lowered during the episode (None: it stays where it is).
    drop: SurfaceDrop | None = None
    # The direction of the tilt's axis in the horizontal plane, from world x towards +y (rad).
    tilt_axis_rad: float = 0.0

    def __post_init__(self):
        if (self.hole_m is not None or self.drop is not None) and not self.is_flat:
            raise ValueError(f"surface {self.name}: hole_m and drop are supported for flat surfaces only")
        if self.hole_m is not None:
            x0, x1, y0, y1 = self.hole_m
            hx, hy = self.size_m[0] / 2, self.size_m[1] / 2
            if not (-hx <= x0 < x1 <= hx and -hy <= y0 < y1 <= hy):
                raise ValueError(f"surface {self.name}: hole_m {self.hole_m} is not inside the patch")

    def covers(self, x_local: float, y_local: float) -> bool:
        """Whether the surface is there at local (x, y): inside the patch, before its end, not in its hole."""
        if abs(x_local) > self.size_m[0] / 2 or abs(y_local) > self.size_m[1] / 2:
            return False
        if self.end_y_m is not None and y_local > self.end_y_m:
            return False
        if self.hole_m is not None:
            x0, x1, y0, y1 = self.hole_m
            if x0 < x_local < x1 and y0 < y_local < y1:
                return False
        return True

    @property
    def rotation(self) -> np.ndarray:
        """Local-to-world rotation (3x3)."""
        c, s = math.cos(self.tilt_rad), math.sin(self.tilt_rad)
        about_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        if self.tilt_axis_rad == 0.0:
            return about_x
        # Rz(axis) Rx(tilt) Rz(-axis): the tilt about the horizontal axis (cos a, sin a, 0).
        ca, sa = math.cos(self.tilt_axis_rad), math.sin(self.tilt_axis_rad)
        turn = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
        return linalg.matmul(linalg.matmul(turn, about_x), turn.T)

    def local_to_world(self, points_local: np.ndarray) -> np.ndarray:
        return linalg.matmul(points_local, self.rotation.T) + np.asarray(self.center_m)

    def world_to_local(self, points_world: np.ndarray) -> np.ndarray:
        return linalg.matmul(np.asarray(points_world) - np.asarray(self.center_m), self.rotation)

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
    """The surface of that name: a registered one, or a procedural one (``waves-0007``,
    :mod:`tmskills.cell.procedural`), which the name alone determines (built on first use, not
    registered)."""
    if isinstance(name_or_surface, Surface):
        return name_or_surface
    try:
        return SURFACES[name_or_surface]
    except (KeyError, TypeError):
        pass
    from tmskills.cell import procedural  # it builds on Surface

    surface = procedural.from_name(name_or_surface) if isinstance(name_or_surface, str) else None
    if surface is None:
        raise UserError(
            f"unknown surface {name_or_surface!r}; known: {sorted(SURFACES)}, or a "
            f"procedural one named FAMILY-SEED (families {', '.join(procedural.FAMILIES)}; "
            f"e.g. waves-0007)"
        )
    return surface


def surface_exists(name: str) -> bool:
    """Whether :func:`get_surface` knows ``name`` (registered, or a procedural surface's name)."""
    from tmskills.cell import procedural

    return name in SURFACES or procedural.is_procedural(name)


register_surface(Surface("planar", is_flat=True))
register_surface(Surface("inclined", tilt_rad=np.deg2rad(15.0), is_flat=True))
register_surface(Surface("curved", height=door_panel))
# The planar and inclined patches compiled as the curved one is, to a height field (zero
# relief, the same 12.5 mm grid), instead of to a box: the check that the representation is
# not part of the label. The pad touches a height field's smooth surface
# (tmskills.cell.smooth_contact), so the same plans cost the same here as on the boxes
# (``scripts/contact_model.py``).
register_surface(Surface("planar_hfield", height=flat))
register_surface(Surface("inclined_hfield", height=flat, tilt_rad=np.deg2rad(15.0)))
# The planar patch with its right half gone and a rigid board 12 cm below: a left-to-right
# wipe planned on "planar" loses contact at y = 0 (the paper's contact-loss experiment).
register_surface(Surface("planar_dropoff", is_flat=True, end_y_m=0.0, board_drop_m=0.12))
# The safety experiments' harder cases (tmskills.morph.experiments). The same edge over a
# board 5 cm and 30 cm down:
register_surface(Surface("planar_dropoff_5cm", is_flat=True, end_y_m=0.0, board_drop_m=0.05))
register_surface(Surface("planar_dropoff_30cm", is_flat=True, end_y_m=0.0, board_drop_m=0.30))
# A 16 x 8 cm hole in the middle of the patch (y from 0 to 8 cm), a pocket 12 cm deep (its
# walls go down to a board): a line along +y loses contact at y = 0 and would find the
# surface again at y = 8 cm.
register_surface(Surface("planar_hole", is_flat=True, hole_m=(-0.08, 0.08, 0.0, 0.08), board_drop_m=0.12))
# The whole patch is lowered by 3 cm in 0.1 s (0.3 m/s), 2 s into the episode (1.4 s into
# the wipe of a skill planned with the 0.6 s approach, APPROACH_S of tmskills.skills.planner).
register_surface(Surface("planar_sinking", is_flat=True, drop=SurfaceDrop(at_s=2.0, depth_m=0.03)))
