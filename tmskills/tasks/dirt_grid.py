"""The dirt of ``WipeDirt-v1`` as a grid of cells, cleaned and summarised in compiled code.

A step of the task cleans under the pad after each of its 10 control periods and then
summarises what is left for the observation; in numpy these held the GIL for a fifth of a
step (``scripts/bench_env.py --vector``), so another environment's thread waited. Compiled
with ``nogil`` they take microseconds and let it run. Cells are visited in the grid's C order,
so ties go as numpy's ``argmin`` over the dirty cells sends them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# The summary's layout (one float array).
F_DIRECTION = 0  # 2: unit vector from the pad to the nearest dirty cell (0 if on it / none)
F_DISTANCE = 2  # distance to it (m; 0 if none)
F_CENTROID = 3  # 2: from the pad to the dirty cells' centroid (m; 0 if none)
N_FEATURES = 5


@njit(cache=True, nogil=True)
def to_local(point, centre, rotation, out):
    """``out[:] = (point - centre) @ rotation``, summed in the order of :func:`linalg.matmul`."""
    for j in range(3):
        out[j] = (
            (point[0] - centre[0]) * rotation[0, j]
            + (point[1] - centre[1]) * rotation[1, j]
            + (point[2] - centre[2]) * rotation[2, j]
        )


@njit(cache=True, nogil=True)
def clean_under(dirt, cx, cy, x, y, radius_m) -> int:
    """Clean the dirty cells whose centres lie within ``radius_m`` of (x, y); how many."""
    r2, count = radius_m * radius_m, 0
    for i in range(dirt.shape[0]):
        for j in range(dirt.shape[1]):
            if dirt[i, j]:
                dx, dy = cx[i, j] - x, cy[i, j] - y
                if dx * dx + dy * dy <= r2:
                    dirt[i, j] = False
                    count += 1
    return count


@njit(cache=True, nogil=True)
def summarise(dirt, cx, cy, x, y, block, features, blocks):
    """What the observation says of the dirt seen from the pad at (x, y): ``features`` (the
    layout above) and ``blocks`` (the dirty share of each ``block`` x ``block`` block)."""
    best, bdx, bdy, sx, sy, n = np.inf, 0.0, 0.0, 0.0, 0.0, 0
    blocks[:] = 0.0
    for i in range(dirt.shape[0]):
        for j in range(dirt.shape[1]):
            if dirt[i, j]:
                dx, dy = cx[i, j] - x, cy[i, j] - y
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best, bdx, bdy = d2, dx, dy
                sx += dx
                sy += dy
                n += 1
                blocks[i // block, j // block] += 1.0
    blocks /= block * block
    features[:] = 0.0
    if n > 0:
        dist = np.sqrt(best)
        if dist > 1e-9:
            features[F_DIRECTION], features[F_DIRECTION + 1] = bdx / dist, bdy / dist
        features[F_DISTANCE] = dist
        features[F_CENTROID], features[F_CENTROID + 1] = sx / n, sy / n


@njit(cache=True, nogil=True)
def clean_periods(
    rows,
    o_drawn,
    o_fn_sum,
    o_n,
    o_contact,
    r_tcp,
    dirt,
    cx,
    cy,
    centre,
    rotation,
    local,
    radius_m,
    lo,
    hi,
    touched,
    sums,
    forces,
):
    """``WipeDirtEnv._step_end``'s loop over a step's control periods, from their rows
    (``tmskills.envs.periods``: the accumulators at ``o_*``, the pad at ``r_tcp``), in its
    arithmetic and order: the energy drawn (net) and paid (the periods that drew), the force's
    excess over ``hi``, the periods in contact and those lost after the first touch, the cells
    cleaned under the pad after each period in contact within [lo, hi]. ``sums`` gets (drawn,
    paid, excess, contact periods, lost periods, cleaned), ``forces`` each period's mean normal
    force; returns whether the pad has touched the surface."""
    drawn = paid = excess = 0.0
    contact_steps = lost_steps = cleaned = 0
    for k in range(rows.shape[0]):
        e = rows[k, o_drawn]
        drawn += e
        paid += 0.0 if e < 0.0 else e
        f_n = rows[k, o_fn_sum] / max(int(rows[k, o_n]), 1)
        forces[k] = f_n
        over = f_n - hi
        excess += (over if over > 0.0 else 0.0) / hi
        in_contact = rows[k, o_contact] != 0.0
        touched = touched or in_contact
        contact_steps += in_contact
        lost_steps += touched and not in_contact
        if in_contact and lo <= f_n <= hi:
            to_local(rows[k, r_tcp : r_tcp + 3], centre, rotation, local)
            cleaned += clean_under(dirt, cx, cy, local[0], local[1], radius_m)
    sums[0], sums[1], sums[2] = drawn, paid, excess
    sums[3], sums[4], sums[5] = contact_steps, lost_steps, cleaned
    return touched
