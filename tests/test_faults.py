"""The compiled fault checks (envs/faults.py): where the surface is not, the pad is over
nothing, as the exact measurement in Python finds."""

import numpy as np
import pytest

from tmskills.cell.surfaces import get_surface
from tmskills.envs import faults


@pytest.mark.parametrize("name", ["planar", "planar_dropoff", "planar_hole", "curved"])
def test_the_compiled_check_rules_a_fault_out_only_where_the_surface_is_not(name):
    """Pads 5 cm below the surface's plane at random points of its patch: the check says
    ``NO_FAULT`` exactly where ``Surface.covers`` says the surface is not there (off its end, in
    its hole), and leaves every covered point to the exact measurement (``MAYBE_INSIDE``)."""
    surface = get_surface(name)
    limits = faults.limits(surface, np.full(7, 10.0), 500.0, 0.03, surface.grid_m)
    bound = faults.height_bound(surface, surface.grid_m)
    hx, hy = surface.size_m[0] / 2, surface.size_m[1] / 2
    rng = np.random.default_rng(0)
    quiet = (np.zeros(7), np.zeros(0, np.int32), np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(3))
    uncovered = 0
    for x, y in zip(rng.uniform(-hx, hx, 400), rng.uniform(-hy, hy, 400)):
        pad = surface.local_to_world(np.array([[x, y, surface.height(np.float64(x), np.float64(y)) - 0.05]]))[0]
        code = faults.fault_code(*quiet[:4], quiet[4], pad, limits, bound, 0.0)
        covered = surface.covers(x, y)
        uncovered += not covered
        assert code == (faults.MAYBE_INSIDE if covered else faults.NO_FAULT), (x, y)
    assert (uncovered > 20) == (name in ("planar_dropoff", "planar_hole"))
