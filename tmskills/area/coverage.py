"""The coverage grid: which cells of the region the pad has wiped, may reach, must keep out of.

A regular grid of ``CELL_M`` cells over the scanned patch in (u, v) (:mod:`tmskills.area.region`).
Three masks of pad *centres* and cells, kept apart because they mean different things:

* ``admissible`` -- where the pad centre may go: inside the region, ``MARGIN_M`` inside the
  scanned patch (the planner's margin: the pad never hangs over the scanned edge) and outside
  every keep-out mark;
* ``reachable`` -- cells of the region the pad can wipe: within ``REACH_RADIUS_M`` of an
  admissible centre (the pad's radius less ``TRACKING_M``, what the pad may lag its plan by).
  Coverage is reported over these cells;
* ``covered`` -- cells the pad face has wiped, from the measured pad position while it pressed;
* ``absent`` -- cells where the scan shows no surface (a hole, a pocket, a step:
  :mod:`tmskills.area.scan_view`, :meth:`set_absent`); pad centres keep a clearance from them,
  so they are never reachable.

:meth:`coverage` is the one account of these areas: the report, the command's line and the
progress bar (:meth:`wiped_reachable_cells`) all read it, and ``wiped`` there is the wiped
part of ``reachable``, never more than it.

A **mark** (:meth:`mark_disc`, :meth:`mark_path`) removes pad centres from ``admissible``:
where contact was lost, where an approach found no surface, or a band given up near a loss;
:meth:`give_up_near_marks` removes cells from ``reachable``: what no stroke can wipe between
marks (pieces too short for a stroke, among losses).
The marks are kept as a list (what they are, where), for the report and the picture.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tmskills.area.region import Region
from tmskills.cell.tool import PAD_RADIUS_M
from tmskills.skills.patterns import MARGIN_M

CELL_M = 0.005
WIPED_RADIUS_M = PAD_RADIUS_M  # a cell counts as wiped when it lies under the pressing pad
TRACKING_M = 0.003
REACH_RADIUS_M = WIPED_RADIUS_M - TRACKING_M


@dataclass
class Mark:
    """A keep-out disc or band for pad centres, and why."""

    kind: str  # "loss" (the watch halted), "miss" (no surface under an approach), "given up"
    points_uv: np.ndarray  # (K, 2): one point (a disc) or a path (a band)
    radius_m: float


@dataclass
class CoverageGrid:
    """Masks over the cells of a patch (see the module docstring); (nu, nv) arrays."""

    u_m: np.ndarray
    v_m: np.ndarray
    extent_uv: tuple
    regions: list[Region] = field(default_factory=list)
    marks: list[Mark] = field(default_factory=list)

    def __post_init__(self):
        shape = (len(self.u_m), len(self.v_m))
        self.uu, self.vv = np.meshgrid(self.u_m, self.v_m, indexing="ij")
        self.in_region = np.zeros(shape, bool)
        self.excluded = np.zeros(shape, bool)
        self.covered = np.zeros(shape, bool)
        self.given_up = np.zeros(shape, bool)
        self.absent = np.zeros(shape, bool)
        self.off_surface = np.zeros(shape, bool)  # pad centres too near an absent cell
        (u0, u1), (v0, v1) = self.extent_uv
        self.inside_margin = (
            (self.uu >= u0 + MARGIN_M)
            & (self.uu <= u1 - MARGIN_M)
            & (self.vv >= v0 + MARGIN_M)
            & (self.vv <= v1 - MARGIN_M)
        )
        self._disc = disc_offsets(REACH_RADIUS_M)
        self._wiped_disc = disc_offsets(WIPED_RADIUS_M)
        for region in list(self.regions):
            self.in_region |= region.contains(self.uu, self.vv)
        self._update()

    @classmethod
    def over(cls, extent_uv, regions: list[Region]) -> CoverageGrid:
        (u0, u1), (v0, v1) = extent_uv
        u = np.arange(u0 + CELL_M / 2, u1, CELL_M)
        v = np.arange(v0 + CELL_M / 2, v1, CELL_M)
        return cls(u, v, extent_uv, list(regions))

    def add_region(self, region: Region) -> None:
        self.regions.append(region)
        self.in_region |= region.contains(self.uu, self.vv)
        self._update()

    def _update(self) -> None:
        self.admissible = self.in_region & self.inside_margin & ~self.excluded & ~self.off_surface
        self.reachable = self.in_region & dilate(self.admissible, self._disc) & ~self.given_up & ~self.absent

    def set_absent(self, absent: np.ndarray, clearance_m: float) -> None:
        """Cells the scan shows no surface in: pad centres stay ``clearance_m`` from each."""
        self.absent = np.asarray(absent, bool).copy()
        self.off_surface = dilate(self.absent, disc_offsets(clearance_m))
        self._update()

    # ------------------------------------------------------------------ marks
    def mark_disc(self, uv, radius_m: float, kind: str) -> Mark:
        """Keep pad centres out of a disc of ``radius_m`` around ``uv``."""
        return self.mark_path(np.atleast_2d(np.asarray(uv, float)), radius_m, kind)

    def mark_path(self, points_uv: np.ndarray, radius_m: float, kind: str) -> Mark:
        """Keep pad centres out of ``radius_m`` around a path's points (a band)."""
        points = np.atleast_2d(np.asarray(points_uv, float))
        for p in points:
            self.excluded |= (self.uu - p[0]) ** 2 + (self.vv - p[1]) ** 2 <= radius_m**2
        mark = Mark(kind, points, float(radius_m))
        self.marks.append(mark)
        self._update()
        return mark

    def give_up_near_marks(self, cells: np.ndarray, distance_m: float) -> int:
        """Give up the ``cells`` (a mask) that lie within ``distance_m`` of a mark's keep-out:
        left over between marks, where the surface is in doubt. Returns how many."""
        near = self.in_region & dilate(self.excluded, disc_offsets(distance_m))
        doubt = cells & near & ~self.given_up
        if doubt.any():
            self.given_up |= doubt
            self.marks.append(Mark("given up", np.stack([self.uu[doubt], self.vv[doubt]], 1), CELL_M / 2))
            self._update()
        return int(doubt.sum())

    def in_marks(self, uv, tolerance_m: float = 0.0) -> np.ndarray:
        """Whether points (..., 2) lie inside a mark (shrunk by ``tolerance_m``)."""
        uv = np.atleast_2d(np.asarray(uv, float))
        out = np.zeros(len(uv), bool)
        for m in self._keep_out():
            d = np.min(np.linalg.norm(uv[:, None, :] - m.points_uv[None], axis=2), axis=1)
            out |= d < m.radius_m - tolerance_m
        return out

    def distances_to_marks_m(self, uv: np.ndarray) -> np.ndarray:
        """Distance of points (K, 2) from the nearest keep-out mark's edge (inf without marks;
        < 0 inside one)."""
        uv = np.atleast_2d(np.asarray(uv, float))
        marks = self._keep_out()
        if not marks:
            return np.full(len(uv), np.inf)
        pts = np.concatenate([m.points_uv for m in marks])
        radius = np.concatenate([np.full(len(m.points_uv), m.radius_m) for m in marks])
        d = np.hypot(uv[:, None, 0] - pts[None, :, 0], uv[:, None, 1] - pts[None, :, 1]) - radius
        return d.min(axis=1)

    def _keep_out(self) -> list[Mark]:
        """The marks that keep pad centres out (not the given-up cells)."""
        return [m for m in self.marks if m.radius_m > CELL_M / 2]

    # ------------------------------------------------------------------ cells
    def index(self, uv) -> tuple[int, int] | None:
        i = int(np.floor((uv[0] - self.u_m[0]) / CELL_M + 0.5))
        j = int(np.floor((uv[1] - self.v_m[0]) / CELL_M + 0.5))
        if 0 <= i < len(self.u_m) and 0 <= j < len(self.v_m):
            return i, j
        return None

    def is_admissible(self, uv) -> np.ndarray:
        """Whether pad centres (K, 2) may go there (nearest cell's verdict; outside: no)."""
        uv = np.atleast_2d(np.asarray(uv, float))
        i = np.floor((uv[:, 0] - self.u_m[0]) / CELL_M + 0.5).astype(int)
        j = np.floor((uv[:, 1] - self.v_m[0]) / CELL_M + 0.5).astype(int)
        ok = (i >= 0) & (i < len(self.u_m)) & (j >= 0) & (j < len(self.v_m))
        out = np.zeros(len(uv), bool)
        out[ok] = self.admissible[i[ok], j[ok]]
        return out

    def wipe(self, uv) -> int:
        """Mark the cells under a pad centred at ``uv`` as wiped; returns how many were new."""
        c = self.index(uv)
        if c is None:
            return 0
        r = int(np.ceil(WIPED_RADIUS_M / CELL_M))
        i0, i1 = max(c[0] - r, 0), min(c[0] + r + 1, len(self.u_m))
        j0, j1 = max(c[1] - r, 0), min(c[1] + r + 1, len(self.v_m))
        near = (self.uu[i0:i1, j0:j1] - uv[0]) ** 2 + (self.vv[i0:i1, j0:j1] - uv[1]) ** 2 <= WIPED_RADIUS_M**2
        before = int(self.covered[i0:i1, j0:j1].sum())
        self.covered[i0:i1, j0:j1] |= near
        return int(self.covered[i0:i1, j0:j1].sum()) - before

    @property
    def remaining(self) -> np.ndarray:
        """Reachable cells not wiped yet: what a plan must still cover."""
        return self.reachable & ~self.covered

    def footprint_cells(self, points_uv: np.ndarray) -> np.ndarray:
        """Mask of the cells a pad centred on a path's points would wipe (nearest cell centres,
        dilated by ``WIPED_RADIUS_M``)."""
        uv = np.atleast_2d(np.asarray(points_uv, float))
        i = np.floor((uv[:, 0] - self.u_m[0]) / CELL_M + 0.5).astype(int)
        j = np.floor((uv[:, 1] - self.v_m[0]) / CELL_M + 0.5).astype(int)
        ok = (i >= 0) & (i < len(self.u_m)) & (j >= 0) & (j < len(self.v_m))
        centres = np.zeros(self.uu.shape, bool)
        centres[i[ok], j[ok]] = True
        return dilate(centres, self._wiped_disc)

    def wiped_reachable_cells(self) -> int:
        """How many reachable cells are wiped: what the progress bar counts, of ``reachable``."""
        return int((self.covered & self.reachable).sum())

    def coverage(self) -> dict:
        """Fractions (0-1) and areas (cm^2): the region; its reachable cells; the wiped part of
        those (``wiped_cm2`` <= ``reachable_cm2``); what was wiped outside them (beyond a mark,
        given up, over an absent cell); and what the scan shows absent."""
        cell_cm2 = (CELL_M * 100) ** 2
        reach = int(self.reachable.sum())
        wiped = self.wiped_reachable_cells()
        return {
            "region_cm2": float(self.in_region.sum() * cell_cm2),
            "reachable_cm2": float(reach * cell_cm2),
            "wiped_cm2": float(wiped * cell_cm2),
            "wiped_outside_cm2": float((self.covered & self.in_region & ~self.reachable).sum() * cell_cm2),
            "absent_cm2": float((self.absent & self.in_region).sum() * cell_cm2),
            "coverage_of_reachable": float(wiped / max(reach, 1)),
            "coverage_of_region": float((self.covered & self.in_region).sum() / max(int(self.in_region.sum()), 1)),
        }


def disc_offsets(radius_m: float) -> list[tuple[int, int]]:
    """Cell offsets (di, dj) within ``radius_m`` of a cell: a disc on the grid."""
    r = int(np.ceil(radius_m / CELL_M))
    return [
        (di, dj)
        for di in range(-r, r + 1)
        for dj in range(-r, r + 1)
        if (di * CELL_M) ** 2 + (dj * CELL_M) ** 2 <= radius_m**2
    ]


def dilate(mask: np.ndarray, offsets) -> np.ndarray:
    """Cells within ``offsets`` (a :func:`disc_offsets` disc) of a True cell of ``mask``."""
    out = np.zeros_like(mask)
    n, m = mask.shape
    for di, dj in offsets:
        out[max(di, 0) : n + min(di, 0), max(dj, 0) : m + min(dj, 0)] |= mask[
            max(-di, 0) : n + min(-di, 0), max(-dj, 0) : m + min(-dj, 0)
        ]
    return out
