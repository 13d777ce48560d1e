"""A surface the scan does not show for the area jobs: the curved panel with a pocket.

``curved_pocket`` is the door panel of :func:`tmskills.cell.surfaces.door_panel` with an
8 x 6 cm pocket 6 cm deep, compiled (like the panel) to a height field, on a 5 mm grid so
that the pocket's walls are steep. Jobs plan on the "curved" scan and run here: the pad
loses the surface at the pocket's rim. The pocket is deeper than an approach searches
(:data:`tmskills.area.job.SEARCH_M`), so an approach over it finds nothing, not its floor.
"""

from __future__ import annotations

import numpy as np

from tmskills.cell.surfaces import Surface, door_panel, register_surface

POCKET_M = (0.02, 0.10, -0.10, -0.04)  # local x0, x1, y0, y1
POCKET_DEPTH_M = 0.06


def panel_with_pocket(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = POCKET_M
    inside = (x > x0) & (x < x1) & (y > y0) & (y < y1)
    return door_panel(x, y) - POCKET_DEPTH_M * inside


CURVED_POCKET = register_surface(Surface("curved_pocket", height=panel_with_pocket, grid_m=0.005))
