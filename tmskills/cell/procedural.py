"""Procedurally generated surfaces: families of smooth random height fields, each drawn from a seed.

A procedural surface is named ``FAMILY-SEED`` (``waves-0007``): the name alone determines it,
so every process that meets the name -- a collection worker, a Ray task, the loader, the
command line's ``--surface`` -- builds the same surface (:func:`tmskills.cell.surfaces.get_surface`
calls :func:`from_name`). Its height over the 0.4 x 0.4 m patch is

    z(x, y) = s * (relief(x, y) + 0.5 (k1 a^2 + k2 b^2))

where ``relief`` is the family's random part (scaled to a drawn peak-to-peak height),
``(a, b)`` are (x, y) turned by a drawn angle and ``k1, k2`` the drawn principal curvatures of
a bowl, dome or saddle; the whole patch is then tilted by a drawn angle about a drawn
horizontal axis (:attr:`Surface.tilt_axis_rad`). The factor ``s <= 1`` lowers the field
where it would be steeper than ``MAX_SLOPE`` or more curved than ``MAX_CURVATURE_1_M``
(relative to the tilted patch's plane), so every member is smooth: the pad (40 mm) follows
it, and the height field's 12.5 mm grid holds ten samples per shortest wavelength.

Families:

* ``waves``: three plane waves (random directions, wavelengths and phases) summed;
* ``bumps``: two to four Gaussian bumps and dents (widths a quarter of a wavelength);
* ``ridges``: one or two straight ridges or grooves (Gaussian profile across a random line).

The ranges (:data:`RANGES`) are stated once here and in ``docs/physics.md``; the draws and
the resulting bounds of each surface are in :attr:`ProceduralHeight.params`. Heights use the
C library's ``sin`` and ``exp`` (:mod:`tmskills.cell.libm`): they become the height field's
data, and numpy's SIMD kernels differ in the last bit between CPUs.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

import numpy as np

from tmskills.cell import libm
from tmskills.cell.surfaces import Surface

FAMILIES = ("waves", "bumps", "ridges")
# Each draw is uniform in its range (the wavelength log-uniform).
RANGES = {
    "relief_m": (0.005, 0.03),  # peak-to-peak height of the random part, before bounding
    "wavelength_m": (0.12, 0.40),  # of the waves; bumps are wavelength/4 wide, ridges /4
    "curvature_1_m": (-1.0, 1.0),  # principal curvatures k1, k2 of the base bowl/saddle
    "tilt_deg": (0.0, 12.0),  # of the whole patch
    "tilt_axis_deg": (0.0, 360.0),  # direction of the tilt axis, from world x
}
MAX_SLOPE = 0.30  # |grad z| within the patch (16.7 degrees from its plane)
MAX_CURVATURE_1_M = 4.0  # |principal curvature| (a 25 cm radius; the curved panel peaks at ~3.1)
SIZE_M = (0.4, 0.4)
CHECK_GRID_M = 0.005  # where slope and curvature are evaluated (finite differences)
_NAME = re.compile(r"(?P<family>[a-z]+)-(?P<seed>\d{4,9})")


def surface_name(family: str, seed: int) -> str:
    """The name of the procedural surface ``seed`` of ``family`` (``waves-0007``)."""
    return f"{family}-{int(seed):04d}"


def is_procedural(name: str) -> bool:
    match = _NAME.fullmatch(name)
    return match is not None and match["family"] in FAMILIES


@dataclass(frozen=True)
class ProceduralHeight:
    """The height function of one procedural surface (picklable: plain numbers).

    ``terms`` are the family's components, ``quad`` = (k1, k2, angle) of the base and ``scale``
    the bounding factor ``s``; ``params`` records the draws and the resulting bounds.
    """

    family: str
    terms: tuple[tuple[float, ...], ...]
    quad: tuple[float, float, float]
    scale: float
    params: tuple[tuple[str, float], ...] = ()

    def __call__(self, x, y) -> np.ndarray:
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return self.scale * _unscaled(self.family, self.terms, self.quad, x, y)


def _unscaled(family: str, terms, quad, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    z = np.zeros(x.shape)
    for term in terms:
        if family == "waves":  # (amplitude, direction, wavelength, phase)
            a, theta, lam, phase = term
            z = z + a * libm.sin(2 * math.pi * (x * math.cos(theta) + y * math.sin(theta)) / lam + phase)
        elif family == "bumps":  # (height, x0, y0, sigma)
            a, x0, y0, sigma = term
            z = z + a * libm.exp(-((x - x0) * (x - x0) + (y - y0) * (y - y0)) / (2 * sigma * sigma))
        else:  # ridges: (height, direction, offset, sigma)
            a, theta, offset, sigma = term
            d = -x * math.sin(theta) + y * math.cos(theta) - offset
            z = z + a * libm.exp(-d * d / (2 * sigma * sigma))
    k1, k2, angle = quad
    c, s = math.cos(angle), math.sin(angle)
    a, b = x * c + y * s, -x * s + y * c
    return z + 0.5 * (k1 * a * a + k2 * b * b)


def _draw_terms(family: str, rng: np.random.Generator) -> list[tuple[float, ...]]:
    lo, hi = RANGES["wavelength_m"]

    def wavelength():
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    hx, hy = SIZE_M[0] / 2, SIZE_M[1] / 2
    if family == "waves":
        return [
            (
                float(rng.uniform(0.5, 1.0)),
                float(rng.uniform(0, math.pi)),
                wavelength(),
                float(rng.uniform(0, 2 * math.pi)),
            )
            for _ in range(3)
        ]
    if family == "bumps":
        return [
            (
                float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)),
                float(rng.uniform(-0.75 * hx, 0.75 * hx)),
                float(rng.uniform(-0.75 * hy, 0.75 * hy)),
                wavelength() / 4,
            )
            for _ in range(int(rng.integers(2, 5)))
        ]
    return [
        (
            float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)),
            float(rng.uniform(0, math.pi)),
            float(rng.uniform(-0.5 * hy, 0.5 * hy)),
            wavelength() / 4,
        )
        for _ in range(int(rng.integers(1, 3)))
    ]


def slope_and_curvature(height, size_m=SIZE_M, grid_m: float = CHECK_GRID_M) -> tuple[float, float, float]:
    """(peak-to-peak height m, max |grad z|, max |principal curvature| 1/m) of ``height`` over
    the patch, from finite differences on a ``grid_m`` grid (curvature of the graph, with the
    slope's correction: ``|kappa| <= |H| / (1 + |grad|^2)^(1/2)`` bounded by ``|H|``'s eigenvalues)."""
    nx, ny = int(round(size_m[0] / grid_m)) + 1, int(round(size_m[1] / grid_m)) + 1
    xs = np.linspace(-size_m[0] / 2, size_m[0] / 2, nx)
    ys = np.linspace(-size_m[1] / 2, size_m[1] / 2, ny)
    gx, gy = np.meshgrid(xs, ys)
    z = np.asarray(height(gx, gy), float)
    zy, zx = np.gradient(z, ys, xs)
    zyy, zyx = np.gradient(zy, ys, xs)
    zxy, zxx = np.gradient(zx, ys, xs)
    # Eigenvalues of the symmetric Hessian [[zxx, zxy], [zxy, zyy]].
    mean, off = 0.5 * (zxx + zyy), np.sqrt(0.25 * (zxx - zyy) ** 2 + (0.5 * (zxy + zyx)) ** 2)
    hess = np.maximum(np.abs(mean + off), np.abs(mean - off))
    return float(z.max() - z.min()), float(np.sqrt(zx * zx + zy * zy).max()), float(hess.max())


def procedural_surface(family: str, seed: int) -> Surface:
    """Draw surface ``seed`` of ``family`` (same seed, same surface, on every machine)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown surface family {family!r}; known: {list(FAMILIES)}")
    if not 0 <= int(seed) < 10**9:
        raise ValueError(f"a procedural surface's seed must be in [0, 1e9), got {seed}")
    rng = np.random.default_rng([int(seed), FAMILIES.index(family), 36])
    relief = float(rng.uniform(*RANGES["relief_m"]))
    terms = _draw_terms(family, rng)
    k1, k2 = (float(rng.uniform(*RANGES["curvature_1_m"])) for _ in range(2))
    quad = (k1, k2, float(rng.uniform(0, math.pi)))
    tilt_deg = float(rng.uniform(*RANGES["tilt_deg"]))
    axis_deg = float(rng.uniform(*RANGES["tilt_axis_deg"]))
    # The random part scaled to the drawn relief, then the whole lowered to the bounds.
    rough = ProceduralHeight(family, tuple(terms), (0.0, 0.0, 0.0), 1.0)
    span = slope_and_curvature(rough)[0]
    terms = [(t[0] * relief / span, *t[1:]) for t in terms]
    whole = ProceduralHeight(family, tuple(terms), quad, 1.0)
    _, slope, curvature = slope_and_curvature(whole)
    scale = min(1.0, MAX_SLOPE / slope, MAX_CURVATURE_1_M / curvature)
    relief_m, slope, curvature = slope_and_curvature(ProceduralHeight(family, tuple(terms), quad, scale))
    params = (
        ("relief_drawn_m", relief),
        ("k1_1_m", k1),
        ("k2_1_m", k2),
        ("tilt_deg", tilt_deg),
        ("tilt_axis_deg", axis_deg),
        ("scale", scale),
        ("relief_m", relief_m),
        ("max_slope", slope),
        ("max_curvature_1_m", curvature),
        ("wavelength_m", float(min(t[2] for t in terms)) if family == "waves" else float(4 * min(t[3] for t in terms))),
    )
    height = ProceduralHeight(family, tuple(terms), quad, scale, params)
    return Surface(
        surface_name(family, seed),
        height=height,
        size_m=SIZE_M,
        tilt_rad=math.radians(tilt_deg),
        tilt_axis_rad=math.radians(axis_deg),
    )


@functools.lru_cache(maxsize=256)
def from_name(name: str) -> Surface | None:
    """The procedural surface called ``name``, or None if the name is not one (cached)."""
    match = _NAME.fullmatch(name)
    if match is None or match["family"] not in FAMILIES:
        return None
    return procedural_surface(match["family"], int(match["seed"]))


def describe(surface: Surface) -> dict | None:
    """The draws and bounds of a procedural surface (None for any other), for the dataset."""
    height = surface.height
    if not isinstance(height, ProceduralHeight):
        return None
    return {"family": height.family, **{k: float(f"{v:.6g}") for k, v in height.params}}
