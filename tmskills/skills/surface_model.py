"""A smooth surface fitted to a point cloud only: a plane for the frame, MLS for the relief.

Why two stages: a least-squares plane gives a local frame (u, v along the surface, w along
its mean normal) in which even the 15-degree inclined slab or an unknown panel is a gentle
height field ``w = h(u, v)``; a moving-least-squares local quadratic (compact smooth weights of
width ``bandwidth_m``) then gives heights and slopes that are smooth in (u, v) and average
the sensor noise. Nothing here knows the analytic surfaces of ``tmskills.cell.surfaces``.

No BLAS or LAPACK call (numpy's ``@``, ``svd``, ``solve``): their kernels differ from CPU to
CPU in the last bits, and every plan is made of these heights and normals. The products and
solves are :mod:`tmskills.cell.linalg`'s, the MLS sums a compiled loop's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from tmskills.cell import linalg
from tmskills.cell.surfaces import Surface, get_surface
from tmskills.skills.scan import scan_surface

BANDWIDTH_M = 0.02  # the pad radius: averages 1 mm range noise to ~0.5 mm and ~1 degree of tilt
SUPPORT_PER_BANDWIDTH = 2.5  # the weight reaches zero at 2.5 bandwidths (50 mm)
RIDGE = 1e-9  # keeps the solve defined where few points are near (the plane, w = 0)


@dataclass(frozen=True)
class SurfaceModel:
    """A fitted surface. World frame, m. ``axes`` columns: e_u, e_v, outward normal of the plane.

    e_u is world +x projected onto the plane (away from the robot), e_v = n x e_u (world +y
    for a level surface), so a path along v runs from the robot's right to its left.
    """

    origin_m: np.ndarray
    axes: np.ndarray
    points_uvw: np.ndarray
    bandwidth_m: float
    extent_uv: tuple[tuple[float, float], tuple[float, float]]

    @property
    def centre_uv(self) -> tuple[float, float]:
        (u0, u1), (v0, v1) = self.extent_uv
        return 0.5 * (u0 + u1), 0.5 * (v0 + v1)

    @property
    def points_m(self) -> np.ndarray:
        """The cloud the model was fitted to, world frame."""
        return self.origin_m + linalg.matmul(self.points_uvw, self.axes.T)

    def to_uvw(self, points_m: np.ndarray) -> np.ndarray:
        return linalg.matmul(np.asarray(points_m, float) - self.origin_m, self.axes)

    def height(self, u, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Height w above the plane and its slopes dw/du, dw/dv at (u, v)."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        w, wu, wv = _mls(self.points_uvw, self.bandwidth_m, u.ravel(), v.ravel())
        return w.reshape(u.shape), wu.reshape(u.shape), wv.reshape(u.shape)

    def point(self, u, v) -> np.ndarray:
        """World point (..., 3) of the fitted surface at (u, v)."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        w, _, _ = self.height(u, v)
        return self.origin_m + linalg.matmul(np.stack([u, v, w], axis=-1), self.axes.T)

    def normal(self, u, v) -> np.ndarray:
        """Outward unit normal (..., 3), world frame, of the fitted surface at (u, v)."""
        _, wu, wv = self.height(u, v)
        n_local = np.stack([-wu, -wv, np.ones_like(wu)], axis=-1)
        n_local /= np.linalg.norm(n_local, axis=-1, keepdims=True)
        return linalg.matmul(n_local, self.axes.T)

    def contains(self, u, v, margin_m: float = 0.0) -> np.ndarray:
        """Whether (u, v) lies inside the scanned extent shrunk by ``margin_m``."""
        (u0, u1), (v0, v1) = self.extent_uv
        u, v = np.asarray(u, float), np.asarray(v, float)
        return (u >= u0 + margin_m) & (u <= u1 - margin_m) & (v >= v0 + margin_m) & (v <= v1 - margin_m)

    def distance_m(self, points_m: np.ndarray) -> np.ndarray:
        """Approximate distance of world points from the fitted surface (height gap x cos slope)."""
        uvw = self.to_uvw(np.atleast_2d(points_m))
        w, wu, wv = self.height(uvw[:, 0], uvw[:, 1])
        return np.abs(uvw[:, 2] - w) / np.sqrt(1.0 + wu**2 + wv**2)


def fit_surface(points_m: np.ndarray, bandwidth_m: float = BANDWIDTH_M) -> SurfaceModel:
    """Fit a :class:`SurfaceModel` to a cloud (N x 3, world frame, m) seen from above."""
    points = np.asarray(points_m, float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 50:
        raise ValueError(f"need a point cloud of at least 50 x 3 points, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("the point cloud contains NaN or inf")
    origin = points.mean(axis=0)
    centred = points - origin
    # The direction the cloud spreads least in: the scatter matrix's eigenvector of the
    # smallest eigenvalue (the SVD's last right-singular vector).
    normal = linalg.symmetric_eigen(linalg.matmul(centred.T, centred))[1][:, 0]
    if normal[2] < 0:  # the sensor looks down, so the outward normal points up
        normal = -normal
    e_u = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    e_u /= linalg.norm(e_u)
    axes = np.column_stack([e_u, np.cross(normal, e_u), normal])
    uvw = linalg.matmul(centred, axes)
    extent = ((float(uvw[:, 0].min()), float(uvw[:, 0].max())), (float(uvw[:, 1].min()), float(uvw[:, 1].max())))
    return SurfaceModel(origin_m=origin, axes=axes, points_uvw=uvw, bandwidth_m=float(bandwidth_m), extent_uv=extent)


@lru_cache(maxsize=16)
def scanned_surface(surface: str | Surface, noise_m: float = 0.0, seed: int = 0) -> SurfaceModel:
    """Scan the named surface's cell and fit it (cached: scans are deterministic per seed)."""
    return fit_surface(scan_surface(get_surface(surface), noise_m=noise_m, seed=seed))


def _mls(uvw: np.ndarray, h: float, uq: np.ndarray, vq: np.ndarray):
    """Moving-least-squares local quadratic: height and slopes at each query (u, v)."""
    normal_eq, rhs = np.zeros((len(uq), 6, 6)), np.zeros((len(uq), 6))
    _weighted_normal_equations(
        np.ascontiguousarray(uvw),
        float(h),
        SUPPORT_PER_BANDWIDTH,
        np.ascontiguousarray(uq, dtype=float),
        np.ascontiguousarray(vq, dtype=float),
        normal_eq,
        rhs,
    )
    c = linalg.solve_spd(normal_eq + RIDGE * np.eye(6), rhs)
    return c[:, 0], c[:, 1] / h, c[:, 2] / h


@njit(cache=True)
def _weighted_normal_equations(uvw, h, support, uq, vq, normal_eq, rhs):
    """Add each query's ``B^T W B`` (lower triangle) and ``B^T W w`` to ``normal_eq`` and ``rhs``.

    A point's row of B is (1, du, dv, du^2, du dv, dv^2), its offsets from the query in
    bandwidths ``h``; W is Wendland's C2 weight, smooth and exactly zero from ``support``
    bandwidths on, so skipping the points that far away changes no sum, and a query's result
    depends on the cloud alone. Summed point by point, in the cloud's order.
    """
    basis = np.empty(6)
    beyond = support * (1.0 + 1e-9)  # certainly outside: skipped before the square root
    for q in range(uq.shape[0]):
        for i in range(uvw.shape[0]):
            du = (uvw[i, 0] - uq[q]) / h
            dv = (uvw[i, 1] - vq[q]) / h
            if abs(du) > beyond or abs(dv) > beyond:
                continue
            r = min(np.sqrt(du * du + dv * dv) / support, 1.0)
            if r >= 1.0:
                continue
            s2 = (1.0 - r) * (1.0 - r)
            weight = s2 * s2 * (4.0 * r + 1.0)
            basis[0], basis[1], basis[2] = 1.0, du, dv
            basis[3], basis[4], basis[5] = du * du, du * dv, dv * dv
            for a in range(6):
                wb = basis[a] * weight
                rhs[q, a] += wb * uvw[i, 2]
                for b in range(a + 1):
                    normal_eq[q, a, b] += wb * basis[b]
