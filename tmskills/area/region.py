"""The region to wipe: the whole scanned patch or a polygon in the surface's (u, v) coordinates.

(u, v) are the fitted plane's coordinates of :class:`tmskills.skills.surface_model.SurfaceModel`
(m; u along e_u, world +x projected onto the plane, away from the robot; v along e_v; the
origin is the scan's centroid, near the patch centre). A region is checked when it is made:
every refusal is one :class:`tmskills.errors.UserError` line saying what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmskills.errors import UserError

MIN_AREA_M2 = 1e-4  # 1 cm^2: anything smaller is a typo, not a job


@dataclass(frozen=True)
class Region:
    """A simple polygon (K x 2 vertices, m, either winding) in surface (u, v) coordinates."""

    vertices_uv: np.ndarray

    def __post_init__(self):
        v = np.asarray(self.vertices_uv, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
            raise UserError(f"a region needs at least 3 (u, v) vertices, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise UserError("a region's vertices must be finite numbers")
        if len(v) > 3 and np.allclose(v[0], v[-1]):
            v = v[:-1]  # a closed ring written out: drop the repeated first vertex
        if _self_intersects(v):
            raise UserError("the region's polygon crosses itself; give its vertices in order around its boundary")
        if abs(_signed_area(v)) < MIN_AREA_M2:
            raise UserError(
                f"the region's area is {abs(_signed_area(v)) * 1e4:.2f} cm^2; "
                f"it must be at least {MIN_AREA_M2 * 1e4:g} cm^2"
            )
        object.__setattr__(self, "vertices_uv", v)

    @classmethod
    def rectangle(cls, u0: float, u1: float, v0: float, v1: float) -> Region:
        if not (u1 > u0 and v1 > v0):
            raise UserError(f"a rectangle needs u0 < u1 and v0 < v1, got u {u0}..{u1}, v {v0}..{v1}")
        return cls(np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]]))

    @classmethod
    def whole(cls, extent_uv) -> Region:
        """The whole scanned patch (a model's ``extent_uv``)."""
        (u0, u1), (v0, v1) = extent_uv
        return cls.rectangle(u0, u1, v0, v1)

    @classmethod
    def parse(cls, text: str, extent_uv) -> Region:
        """``"all"`` (the whole patch) or ``"u,v;u,v;u,v[;...]"`` (m), as the command line takes it."""
        text = text.strip()
        if text.lower() in ("all", "whole", ""):
            return cls.whole(extent_uv)
        try:
            points = [[float(x) for x in p.split(",")] for p in text.split(";") if p.strip()]
        except ValueError:
            raise UserError(f"cannot read region {text!r}: give 'all' or vertices 'u,v;u,v;u,v' in metres") from None
        if any(len(p) != 2 for p in points):
            raise UserError(f"cannot read region {text!r}: each vertex is 'u,v' (two numbers)")
        region = cls(np.array(points))
        region.check_inside(extent_uv)
        return region

    @property
    def area_m2(self) -> float:
        return abs(_signed_area(self.vertices_uv))

    @property
    def bounds_uv(self) -> tuple[tuple[float, float], tuple[float, float]]:
        lo, hi = self.vertices_uv.min(axis=0), self.vertices_uv.max(axis=0)
        return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))

    def contains(self, u, v) -> np.ndarray:
        """Whether points (u, v) lie inside the polygon (even-odd rule; arrays broadcast)."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        inside = np.zeros(u.shape, bool)
        poly = self.vertices_uv
        for (ua, va), (ub, vb) in zip(poly, np.roll(poly, -1, axis=0)):
            crosses = (va > v) != (vb > v)
            with np.errstate(divide="ignore", invalid="ignore"):
                u_cross = ua + (v - va) * (ub - ua) / (vb - va)
            inside ^= crosses & (u < u_cross)
        return inside

    def check_inside(self, extent_uv) -> Region:
        """Refuse a region that does not overlap the scanned patch at all."""
        (u0, u1), (v0, v1) = extent_uv
        (a0, a1), (b0, b1) = self.bounds_uv
        if a1 <= u0 or a0 >= u1 or b1 <= v0 or b0 >= v1:
            raise UserError(
                f"the region (u {a0:.3f}..{a1:.3f}, v {b0:.3f}..{b1:.3f} m) lies outside "
                f"the scanned patch (u {u0:.3f}..{u1:.3f}, v {v0:.3f}..{v1:.3f} m)"
            )
        return self


def _signed_area(v: np.ndarray) -> float:
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def _self_intersects(v: np.ndarray) -> bool:
    """Whether two non-adjacent edges cross (or the polygon repeats a vertex)."""
    n = len(v)
    edges = [(v[i], v[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbours share a vertex
            if _segments_cross(*edges[i], *edges[j]):
                return True
    return len(np.unique(np.round(v, 9), axis=0)) < n


def _segments_cross(p1, p2, q1, q2) -> bool:
    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return d1 * d2 < 0 and d3 * d4 < 0
