"""The four basic wiping motions as paths in a surface's (u, v) parameters (m).

Each pattern is drawn from a ``numpy.random.Generator`` (so a seed reproduces it) and
lies, whole, inside the given ``bounds_uv``: the planner passes the scanned extent shrunk
by ``MARGIN_M`` so the 20 mm pad never hangs over an edge. A path comes back densely
resampled by arc length with exactly ``length_m`` of travel; timing is the planner's job.
Sines, cosines and rotations are :mod:`tmskills.cell.libm`'s and :mod:`tmskills.cell.linalg`'s,
so a seed draws the same path, to the bit, on every x86-64 CPU.

| pattern | what a person would do | drawn parameters |
|---|---|---|
| line | one straight stroke | orientation, start |
| zigzag | raster strokes joined by U-turns | lane length, lane spacing, orientation, start |
| spiral | circles that widen (growth 0: a circle) | start radius, growth per turn, phase, turning direction, centre |
| random | a hand-guided demo: smooth random curve | heading, drift and three sine wiggles of the heading, start |
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tmskills.cell import libm, linalg
from tmskills.cell.tool import PAD_RADIUS_M
from tmskills.errors import UserError

PATTERNS = ("line", "zigzag", "spiral", "random")
MARGIN_M = PAD_RADIUS_M + 0.005  # the pad's rim stays 5 mm inside the scanned patch
PATH_STEP_M = 0.0005  # arc-length spacing of the returned points
MIN_RADIUS_M = 0.02  # tightest bend of a random curve: 0.13 m/s^2 at 0.05 m/s
_TRIES = 200

Bounds = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class PatternPath:
    """A wiping path: ``uv`` (M x 2, m) from start to end at ``PATH_STEP_M`` arc-length spacing."""

    pattern: str
    uv: np.ndarray
    length_m: float
    params: dict


def sample_path(pattern: str, rng: np.random.Generator, bounds_uv: Bounds, length_m: float) -> PatternPath:
    """Draw one ``pattern`` path of ``length_m`` inside ``bounds_uv`` ((u0, u1), (v0, v1))."""
    if pattern not in PATTERNS:
        raise UserError(f"unknown pattern {pattern!r}; known: {', '.join(PATTERNS)}")
    (u0, u1), (v0, v1) = bounds_uv
    if not (u1 > u0 and v1 > v0 and length_m > 0):
        raise UserError(f"empty bounds {bounds_uv} or non-positive length {length_m}")
    draw = {"line": _line, "zigzag": _zigzag, "spiral": _spiral, "random": _random}[pattern]
    for _ in range(_TRIES):
        drawn = draw(rng, np.asarray(bounds_uv, float), length_m)
        if drawn is not None:
            uv, params = drawn
            params["start_uv"] = [float(uv[0, 0]), float(uv[0, 1])]
            return PatternPath(pattern, uv, float(length_m), params)
    raise UserError(
        f"a {pattern} path of {length_m:.3f} m does not fit in the patch "
        f"{(u1 - u0):.3f} x {(v1 - v0):.3f} m; shorten the duration or slow down"
    )


def resample_by_length(uv: np.ndarray, length_m: float) -> np.ndarray | None:
    """The first ``length_m`` of a polyline at ``PATH_STEP_M`` spacing (None if it is shorter)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))])
    if s[-1] < length_m - 1e-9:
        return None
    targets = np.append(np.arange(0.0, length_m, PATH_STEP_M), length_m)
    return np.stack([np.interp(targets, s, uv[:, 0]), np.interp(targets, s, uv[:, 1])], axis=1)


def _place(rng, shape_uv: np.ndarray | None, bounds: np.ndarray) -> np.ndarray | None:
    """Shift a shape to a uniformly drawn position where it fits in ``bounds`` (None if nowhere,
    or if there is no shape: :func:`resample_by_length` found it too short)."""
    if shape_uv is None:
        return None
    low = bounds[:, 0] - shape_uv.min(axis=0)
    high = bounds[:, 1] - shape_uv.max(axis=0)
    if np.any(low > high):
        return None
    return shape_uv + rng.uniform(low, high)


def _rotate(uv: np.ndarray, theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return linalg.matmul(uv, np.array([[c, s], [-s, c]]))


def _line(rng, bounds, length_m):
    theta = rng.uniform(-np.pi, np.pi)
    shape = resample_by_length(np.array([[0.0, 0.0], [math.cos(theta), math.sin(theta)]]) * length_m, length_m)
    uv = _place(rng, shape, bounds)
    return None if uv is None else (uv, {"orientation_rad": float(theta)})


def _zigzag(rng, bounds, length_m):
    """Lanes of ``lane_m`` along local x, ``spacing_m`` apart (< pad diameter: strokes overlap)."""
    # At least three lanes where the length allows: a raster, not a hairpin.
    lane_m = rng.uniform(0.05, max(0.05, min(0.2, length_m / 3)))
    spacing_m = rng.uniform(0.02, 0.035)
    theta, side = rng.uniform(-np.pi, np.pi), rng.choice([-1.0, 1.0])
    r = spacing_m / 2
    turn = np.linspace(0.0, np.pi, 100)
    pieces, length, k = [], 0.0, 0
    while length < length_m:
        y = k * spacing_m
        xs = np.linspace(0.0, lane_m, 100)
        if k % 2 == 0:  # left to right, then a U-turn bulging to +x
            pieces += [
                np.stack([xs, np.full_like(xs, y)], 1),
                np.stack([lane_m + r * libm.sin(turn), y + r - r * libm.cos(turn)], 1),
            ]
        else:  # right to left, then a U-turn bulging to -x
            pieces += [
                np.stack([xs[::-1], np.full_like(xs, y)], 1),
                np.stack([-r * libm.sin(turn), y + r - r * libm.cos(turn)], 1),
            ]
        length += lane_m + np.pi * r
        k += 1
    shape = np.concatenate(pieces) * [1.0, side]
    uv = _place(rng, resample_by_length(_rotate(shape, theta), length_m), bounds)
    params = {"lane_m": float(lane_m), "spacing_m": float(spacing_m), "orientation_rad": float(theta)}
    return None if uv is None else (uv, params)


def _spiral(rng, bounds, length_m):
    """An Archimedean spiral r = r0 + growth * turns; growth 0 is a circle."""
    r0, growth = rng.uniform(0.02, 0.05), rng.uniform(0.005, 0.02)
    if rng.uniform() < 0.25:
        growth = 0.0
    phase, direction = rng.uniform(-np.pi, np.pi), rng.choice([-1.0, 1.0])
    phi = np.linspace(0.0, 1.1 * length_m / r0, int(length_m / r0 * 200) + 2)
    radius = r0 + growth * phi / (2 * np.pi)
    ang = phase + direction * phi
    shape = resample_by_length(np.stack([radius * libm.cos(ang), radius * libm.sin(ang)], 1), length_m)
    uv = _place(rng, shape, bounds)
    params: dict[str, float | list[float]] = {
        "start_radius_m": float(r0),
        "growth_m_per_turn": float(growth),
        "phase_rad": float(phase),
        "direction": float(direction),
    }
    if uv is not None and shape is not None:  # (a placed path had a shape)
        params["centre_uv"] = [float(c) for c in (uv[0] - shape[0])]
    return None if uv is None else (uv, params)


def _random(rng, bounds, length_m):
    """A smooth random curve like a hand-guided demo: its heading is a random smooth function.

    heading(s) = h0 + s / turn_radius + sum_k a_k sin(2 pi s / wavelength_k + phase_k), so the
    path is arc-length parametrised and its curvature is known; curves that bend tighter
    than ``MIN_RADIUS_M`` (a jerk the arm would not be taught) are drawn again.
    """
    k = 3
    amplitude = rng.uniform(0.2, 1.0, k)
    wavelength = rng.uniform(0.08, 0.4, k)
    phase = rng.uniform(-np.pi, np.pi, k)
    curl = rng.uniform(-1.0, 1.0) / 0.15  # a slow drift of the heading, 1/m
    heading0 = rng.uniform(-np.pi, np.pi)
    s = np.linspace(0.0, length_m, int(np.ceil(length_m / PATH_STEP_M)) + 1)
    arg = 2 * np.pi * s[:, None] / wavelength + phase
    heading = heading0 + curl * s + np.sum(amplitude * libm.sin(arg), axis=1)
    curvature = curl + np.sum(amplitude * 2 * np.pi / wavelength * libm.cos(arg), axis=1)
    if np.max(np.abs(curvature)) > 1.0 / MIN_RADIUS_M:
        return None
    step = np.diff(s)[:, None] * np.stack([libm.cos(heading[:-1]), libm.sin(heading[:-1])], 1)
    shape = resample_by_length(np.vstack([[0.0, 0.0], np.cumsum(step, axis=0)]), length_m)
    uv = None if shape is None else _place(rng, shape, bounds)
    params = {
        "heading_rad": float(heading0),
        "curl_1_m": float(curl),
        "amplitudes_rad": amplitude.tolist(),
        "wavelengths_m": wavelength.tolist(),
        "phases_rad": phase.tolist(),
    }
    return None if uv is None else (uv, params)
