"""The faults that end a wiping episode, checked in compiled code after every control period.

In Python these checks held the GIL for a fifth of a ``Wiping-v0`` step, time in which another
environment's thread could not run (``scripts/bench_env.py --vector``); compiled with
``nogil`` they cost a microsecond and leave the GIL to the others.

The checks and their order are those of "Episode End" in :class:`tmskills.envs.WipingEnv`:
MuJoCo's instability warnings, the arm's joint speeds, the contact force, and the pad inside
the surface. The last needs the surface's own height function, which is Python (any
registered surface); the compiled check rules it out where the surface is not (off the patch,
past its end, in its hole, as ``Surface.covers``) and against an upper bound of the height per
grid cell, and only a pad that may be deeper than the limit is measured exactly, in Python.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tmskills.cell.surfaces import Surface

NO_FAULT, UNSTABLE, JOINT_SPEED, FORCE, MAYBE_INSIDE = range(5)
N_ARM = 7

# The limits' layout (one float array).
L_DQ = 0  # 7: joint speed limits (rad/s)
L_FORCE = 7  # contact force limit (N)
L_DEPTH = 8  # penetration limit (m)
L_CENTRE = 9  # 3: the surface's centre (world)
L_ROT = 12  # 9: its local-to-world rotation, row-major
L_HALF = 21  # 2: half its size along local x, y (m)
L_CELL = 23  # the bound grid's cell (m)
L_END_Y = 24  # where the surface ends along local y (m; inf: it does not)
L_HOLE = 25  # 4: its hole's x0, x1, y0, y1 (m; an empty one where it has none)
N_LIMITS = 29

BOUND_SAMPLES = 5  # samples per cell edge of the height's upper bound
BOUND_MARGIN_M = 1e-3  # added to the sampled maximum (a height may peak between samples)
EDGE_M = 1e-9  # the compiled frame change may round a point at the patch's edge outside


def height_bound(surface: Surface, cell_m: float) -> np.ndarray:
    """(ny, nx) upper bounds of the surface's local height, one per ``cell_m`` cell: the
    maximum of ``BOUND_SAMPLES`` x ``BOUND_SAMPLES`` samples plus ``BOUND_MARGIN_M`` and the
    largest step between neighbouring samples (a height may peak between them)."""
    hx, hy = surface.size_m[0] / 2, surface.size_m[1] / 2
    nx, ny = max(int(np.ceil(2 * hx / cell_m)), 1), max(int(np.ceil(2 * hy / cell_m)), 1)
    k = BOUND_SAMPLES
    xs = np.linspace(-hx, -hx + nx * cell_m, nx * (k - 1) + 1)
    ys = np.linspace(-hy, -hy + ny * cell_m, ny * (k - 1) + 1)
    gx, gy = np.meshgrid(np.minimum(xs, hx), np.minimum(ys, hy))
    z = np.asarray(surface.height(gx, gy), dtype=float)
    step = max(np.abs(np.diff(z, axis=0)).max(initial=0.0), np.abs(np.diff(z, axis=1)).max(initial=0.0))
    bound = np.empty((ny, nx))
    for iy in range(ny):
        for ix in range(nx):
            bound[iy, ix] = z[iy * (k - 1) : (iy + 1) * (k - 1) + 1, ix * (k - 1) : (ix + 1) * (k - 1) + 1].max()
    return bound + BOUND_MARGIN_M + step


def limits(surface: Surface, dq_max: np.ndarray, force_n: float, depth_m: float, cell_m: float) -> np.ndarray:
    """The limits array of :func:`fault_code` for ``surface`` where it is now."""
    out = np.zeros(N_LIMITS)
    out[L_DQ : L_DQ + N_ARM] = dq_max
    out[L_FORCE], out[L_DEPTH] = force_n, depth_m
    out[L_CENTRE : L_CENTRE + 3] = surface.center_m
    out[L_ROT : L_ROT + 9] = surface.rotation.ravel()
    out[L_HALF], out[L_HALF + 1] = surface.size_m[0] / 2, surface.size_m[1] / 2
    out[L_CELL] = cell_m
    out[L_END_Y] = np.inf if surface.end_y_m is None else surface.end_y_m
    out[L_HOLE : L_HOLE + 4] = (0.0, 0.0, 0.0, 0.0) if surface.hole_m is None else surface.hole_m
    return out


@njit(cache=True, nogil=True)
def fault_code(qvel, warnings, watched, warning_base, force, tcp_pos, limits, bound, offset_m):
    """The first fault of "Episode End", as a code: ``NO_FAULT`` ... ``MAYBE_INSIDE`` (the pad
    may be more than the limit inside the surface; measure it exactly).

    ``warnings`` is MuJoCo's ``data.warning.number``, ``watched`` the indices that count and
    ``warning_base`` their counts at the episode's start; ``force`` the F/T force (N);
    ``offset_m`` how far a moving surface is below its place now.
    """
    for i in range(watched.shape[0]):
        if warnings[watched[i]] != warning_base[i]:
            return UNSTABLE
    for i in range(N_ARM):
        if abs(qvel[i]) > limits[L_DQ + i]:
            return JOINT_SPEED
    if (force[0] * force[0] + force[1] * force[1]) + force[2] * force[2] > limits[L_FORCE] ** 2:
        return FORCE
    local = np.zeros(3)
    for j in range(3):
        for i in range(3):
            local[j] += (tcp_pos[i] - limits[L_CENTRE + i]) * limits[L_ROT + 3 * i + j]
    hx, hy, cell = limits[L_HALF], limits[L_HALF + 1], limits[L_CELL]
    if abs(local[0]) > hx + EDGE_M or abs(local[1]) > hy + EDGE_M:
        return NO_FAULT
    # Where the surface is not (past its end, in its hole: ``Surface.covers``) the pad is over
    # nothing, as the exact measurement would find: a pad fallen off a drop-off edge is no fault.
    if local[1] > limits[L_END_Y] + EDGE_M:
        return NO_FAULT
    x0, x1, y0, y1 = limits[L_HOLE], limits[L_HOLE + 1], limits[L_HOLE + 2], limits[L_HOLE + 3]
    if x0 + EDGE_M < local[0] < x1 - EDGE_M and y0 + EDGE_M < local[1] < y1 - EDGE_M:
        return NO_FAULT
    ix = min(max(int((local[0] + hx) / cell), 0), bound.shape[1] - 1)
    iy = min(max(int((local[1] + hy) / cell), 0), bound.shape[0] - 1)
    if bound[iy, ix] - offset_m - local[2] > limits[L_DEPTH]:
        return MAYBE_INSIDE
    return NO_FAULT
