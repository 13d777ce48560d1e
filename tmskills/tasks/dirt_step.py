"""The dirt task's per-step arithmetic in compiled code: its reference on a flat surface and its
observation.

``WipeDirt-v1``'s ten control periods and its cleaning were compiled already; what a pooled step
still spent in Python was its reference (the target's glide, ~130 us of numpy on small arrays)
and its observation (~35 us): 15 % of a step held the GIL (``scripts/bench_env.py --serial``).
Here both are one ``nogil`` call each, with :class:`tmskills.tasks.wipe_dirt.WipeDirtEnv`'s
numpy arithmetic in its order, so the same bits (``tests/test_tasks.py`` steps both side by
side): numpy's three-term sums (:func:`tmskills.cell.linalg.dot`) start from +0.0 and add left
to right, ``np.maximum``/``np.minimum`` keep their first operand on a tie, and a float64 becomes
float32 by one rounding, as ``np.array(..., dtype=np.float32)`` makes it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tmskills.tasks import dirt_grid


@njit(cache=True, nogil=True)
def glide_flat(
    velocity,
    v_cmd,
    frac,
    target,
    dt,
    half,
    rotation,
    centre,
    last_point,
    flat_quat,
    f0,
    f1,
    v,
    xy,
    pos,
    quat,
    twist,
    force,
):
    """``WipeDirtEnv._reference`` on a flat surface: the target's velocity ramps from ``velocity``
    to ``v_cmd`` over the step's ticks (``frac``), it glides from ``target`` and stops at the
    square's edge (``half``); ``pos`` gets the surface point under it (local (x, y, 0) turned by
    ``rotation`` and moved to ``centre``), ``twist`` its finite-difference velocity from
    ``last_point``, ``quat`` the surface's one orientation, ``force`` the ramp from ``f0`` to
    ``f1``. ``velocity``, ``target`` and ``last_point`` are updated in place; ``v`` and ``xy``
    are scratch of the step's (ticks, 2)."""
    n = frac.shape[0]
    for k in range(n):
        for j in range(2):
            v[k, j] = velocity[j] + (v_cmd[j] - velocity[j]) * frac[k]
    outside = False
    for j in range(2):
        c = 0.0
        for k in range(n):
            c = v[k, j] if k == 0 else c + v[k, j]  # np.cumsum: the first term as it is
            xy[k, j] = target[j] + c * dt
            outside = outside or abs(xy[k, j]) > half
    if outside:  # _integrate_clipped: the target stops at the square's edge
        for j in range(2):
            p = target[j]
            for k in range(n):
                p = min(max(p + v[k, j] * dt, -half), half)
                xy[k, j] = p
    for j in range(2):
        end = xy[n - 1, j]
        at_wall = abs(end) >= half - 1e-12 and np.sign(v_cmd[j]) == np.sign(end)
        velocity[j] = 0.0 if at_wall else v_cmd[j]
        target[j] = end
    for k in range(n):
        x, y = xy[k, 0], xy[k, 1]
        for j in range(3):
            pos[k, j] = (((0.0 + x * rotation[j, 0]) + y * rotation[j, 1]) + 0.0 * rotation[j, 2]) + centre[j]
        for j in range(3):
            previous = last_point[j] if k == 0 else pos[k - 1, j]
            twist[k, j] = (pos[k, j] - previous) / dt
            twist[k, 3 + j] = 0.0
        for j in range(4):
            quat[k, j] = flat_quat[j]
        force[k] = f0 + (f1 - f0) * frac[k]
    for j in range(3):
        last_point[j] = pos[n - 1, j]


@njit(cache=True, nogil=True)
def _f32_maximum(a, b):
    return a if a >= b or a != a else b  # np.maximum: the first operand on a tie (and NaN)


@njit(cache=True, nogil=True)
def _f32_minimum(a, b):
    return a if a <= b or a != a else b


@njit(cache=True, nogil=True)
def observe(
    dirt,
    cx,
    cy,
    pad_world,
    centre,
    rotation,
    local,
    block,
    features,
    blocks,
    twist,
    half,
    vmax,
    target,
    velocity,
    head,
    low,
    high,
    obs,
):
    """``WipeDirtEnv._get_obs``: ``head`` holds its entries 8-13 (normal force, force command,
    contact, tank and time already scaled, the cleaned fraction); the pad at ``pad_world``
    (turned into the surface's frame, into ``local``) and its world ``twist`` give the rest, the
    dirt's summary (:func:`dirt_grid.summarise`) the map. Written into the float32 ``obs``, NaN
    as 0, clipped to [``low``, ``high``]."""
    dirt_grid.to_local(pad_world, centre, rotation, local)
    x, y = local[0], local[1]
    dirt_grid.summarise(dirt, cx, cy, x, y, block, features, blocks)
    vx = (twist[0] * rotation[0, 0] + twist[1] * rotation[1, 0]) + twist[2] * rotation[2, 0]
    vy = (twist[0] * rotation[0, 1] + twist[1] * rotation[1, 1]) + twist[2] * rotation[2, 1]
    obs[0] = x / half
    obs[1] = y / half
    obs[2] = vx / vmax
    obs[3] = vy / vmax
    obs[4] = target[0] / half
    obs[5] = target[1] / half
    obs[6] = velocity[0] / vmax
    obs[7] = velocity[1] / vmax
    for j in range(6):
        obs[8 + j] = head[j]
    obs[14] = features[dirt_grid.F_DIRECTION]
    obs[15] = features[dirt_grid.F_DIRECTION + 1]
    obs[16] = features[dirt_grid.F_DISTANCE] / half
    obs[17] = features[dirt_grid.F_CENTROID] / half
    obs[18] = features[dirt_grid.F_CENTROID + 1] / half
    m = 19
    for i in range(blocks.shape[0]):
        for j in range(blocks.shape[1]):
            obs[m] = blocks[i, j]
            m += 1
    for i in range(obs.shape[0]):
        value = obs[i]
        if value != value:
            value = np.float32(0.0)
        obs[i] = _f32_minimum(_f32_maximum(value, low[i]), high[i])
