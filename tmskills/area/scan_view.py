"""What the scan shows: the surface that is there, and the holes, pockets and steps it does not cover.

The planner's fitted surface (:class:`tmskills.skills.surface_model.SurfaceModel`) is smooth
by construction: its moving-least-squares fit blends every point within 5 cm, so a hole's
walls, a pocket's floor or the top of a step pull the fitted heights and normals down (or
up) far around the defect. A stroke planned across it dips and tilts so fast that the
executability check (:meth:`tmskills.skill.Skill.check_executable`) refuses it, or the arm
outruns its joint limits. Before planning, the cloud is therefore read on the coverage
grid's 5 mm cells:

* each cell's **top** height: the highest point that falls in it (a wall seen from above
  adds lower points to the cells at its rim; the top is the rim's);
* neighbouring cells are **one surface** where their tops differ by less than ``STEP_M``
  (45 degrees over a cell: the surfaces here slope below 15 degrees, a wall or a step is
  far steeper);
* the **surface** is the largest such piece; small gaps between sampled rays are closed
  (``GAP_CELLS``);
* every other cell inside the scanned patch is **absent**: not seen at all (a hole whose
  floor the sensor does not see), seen below the surface (a pocket's floor, a board under a
  hole) or above it (a step).

The job keeps pad centres ``CLEARANCE_M`` from absent cells (the pad's rim 5 mm inside the
surface that is there, as :data:`tmskills.skills.patterns.MARGIN_M` keeps it inside the scanned
patch) and plans on a model fitted to the surface's own points only, in the scan's frame
(the same (u, v) a region is given in). A scan with nothing absent leaves the model as it
was: the plan on an ordinary surface does not change. A transit passes what the scan shows
above the surface (a step) ``RAISED_CLEARANCE_M`` over its top (:meth:`ScanView.transit_lift_m`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from tmskills.area.coverage import CELL_M, dilate, disc_offsets
from tmskills.cell.tool import PAD_RADIUS_M
from tmskills.skills.patterns import MARGIN_M
from tmskills.skills.surface_model import SurfaceModel

STEP_M = 0.005  # tops of neighbouring 5 mm cells further apart than this: a wall, not a slope
REACH_CELLS = 2  # cells this far apart are neighbours: one row of cells no ray fell in joins nothing apart
GAP_CELLS = 1  # gaps of up to this many cells between rays are surface, not a hole
MIN_DEFECT_CM2 = 1.0  # smaller absent pieces are sampling, not a defect
# Pad centres keep this far from an absent cell's centre: a cell with one point on the rim
# counts as surface, so the real edge may lie up to a cell beyond (a cell's diagonal at a
# corner); the pad's rim then stays 5 mm inside what is there, as MARGIN_M keeps it inside
# the scanned patch.
CLEARANCE_M = MARGIN_M + float(np.hypot(CELL_M, CELL_M))


@dataclass
class ScanView:
    """The scan read on a coverage grid (module docstring)."""

    present: np.ndarray  # (nu, nv) cells where the scan sees the surface
    absent: np.ndarray  # (nu, nv) cells inside the patch where it does not
    model: SurfaceModel  # fitted to the surface's own points (the input if none is absent)
    defects: list[dict] = field(default_factory=list)  # one per absent piece: kind, area, where
    raised_uvw: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # points above the surface

    def transit_lift_m(self, p0_uvw, p1_uvw, lift_m: float) -> float:
        """How far out a transit from ``p0_uvw`` to ``p1_uvw`` (pad centres, the scan's frame)
        must go so that its straight move clears every raised point within the pad's radius
        and ``RAISED_CLEARANCE_M`` of its path by ``RAISED_CLEARANCE_M``: ``lift_m`` at least."""
        if not len(self.raised_uvw):
            return lift_m
        p0, p1 = np.asarray(p0_uvw, float), np.asarray(p1_uvw, float)
        d = p1[:2] - p0[:2]
        t = np.clip((self.raised_uvw[:, :2] - p0[:2]) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
        off = np.linalg.norm(self.raised_uvw[:, :2] - (p0[:2] + t[:, None] * d), axis=1)
        near = off < PAD_RADIUS_M + RAISED_CLEARANCE_M
        if not near.any():
            return lift_m
        below = self.raised_uvw[near, 2] - (p0[2] + t[near] * (p1[2] - p0[2]))
        return max(lift_m, float(below.max()) + RAISED_CLEARANCE_M)

    def to_dict(self) -> dict:
        return {"absent_cm2": float(self.absent.sum() * CELL_CM2), "defects": self.defects}


CELL_CM2 = (100 * CELL_M) ** 2
RAISED_CLEARANCE_M = 0.01  # a transit passes a step this far above it (and this far beside the pad)


def read_scan(model: SurfaceModel, u_m: np.ndarray, v_m: np.ndarray) -> ScanView:
    """Read ``model``'s cloud on the cells centred at ``u_m`` x ``v_m`` (module docstring)."""
    cell = float(u_m[1] - u_m[0]) if len(u_m) > 1 else 0.005
    pts = model.points_uvw
    i = np.floor((pts[:, 0] - u_m[0]) / cell + 0.5).astype(int)
    j = np.floor((pts[:, 1] - v_m[0]) / cell + 0.5).astype(int)
    shape = (len(u_m), len(v_m))
    inside = (i >= 0) & (i < shape[0]) & (j >= 0) & (j < shape[1])
    top = np.full(shape, -np.inf)
    np.maximum.at(top, (i[inside], j[inside]), pts[inside, 2])
    seen = np.isfinite(top)
    surface = _largest_piece(top, seen)
    present = _close(surface, GAP_CELLS) | surface
    # The outermost ring of cells lies partly outside the patch: its gaps are the patch's
    # edge (the planner's margin keeps the pad off it), not a hole.
    ring = np.zeros(shape, bool)
    ring[[0, -1], :] = ring[:, [0, -1]] = True
    absent = ~present & ~(ring & ~seen)
    defects, kept_pieces = [], []
    for piece in _pieces(absent):
        area = float(piece.sum() * CELL_CM2)
        if area < MIN_DEFECT_CM2:
            absent &= ~piece
            continue
        defects.append(_describe(piece, seen, top, surface, u_m, v_m, area))
        kept_pieces.append(piece)
    if not absent.any():
        return ScanView(present | ~absent, absent, model, [])
    keep = inside.copy()
    keep[inside] = present[i[inside], j[inside]] & (pts[inside, 2] >= top[i[inside], j[inside]] - STEP_M)
    raised = np.zeros(shape, bool)
    for piece, defect in zip(kept_pieces, defects):
        if defect["kind"] == "above":
            raised |= piece
    up = inside.copy()
    up[inside] = raised[i[inside], j[inside]]
    return ScanView(~absent, absent, replace(model, points_uvw=pts[keep]), defects, pts[up])


def _largest_piece(top: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """The largest piece of seen cells joined through neighbours up to ``REACH_CELLS`` apart
    (across a row the rays happened to miss) whose tops differ by less than ``STEP_M`` per cell.
    Union-find over the links, vectorised: hook each link's larger root under its smaller, then
    compress paths, until no link joins two roots."""
    n, m = top.shape
    flat = np.arange(n * m).reshape(n, m)
    top = np.where(seen, top, 0.0)  # unseen cells link to nothing; no inf - inf
    a_parts: list[np.ndarray] = []
    b_parts: list[np.ndarray] = []
    for da in range(REACH_CELLS + 1):
        for db in range(-REACH_CELLS, REACH_CELLS + 1):
            if (da == 0 and db <= 0) or da * da + db * db > REACH_CELLS * REACH_CELLS:
                continue  # each link once
            a = (slice(0, n - da), slice(max(-db, 0), m - max(db, 0)))
            b = (slice(da, n), slice(max(db, 0), m - max(-db, 0)))
            link = seen[a] & seen[b] & (np.abs(top[a] - top[b]) < STEP_M * np.hypot(da, db))
            a_parts.append(flat[a][link])
            b_parts.append(flat[b][link])
    a_idx, b_idx = np.concatenate(a_parts), np.concatenate(b_parts)
    parent = np.arange(n * m)
    while True:
        pa, pb = parent[a_idx], parent[b_idx]
        apart = pa != pb
        if not apart.any():
            break
        np.minimum.at(parent, np.maximum(pa, pb)[apart], np.minimum(pa, pb)[apart])
        while True:
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
    roots = parent.reshape(n, m)
    if not seen.any():
        return np.zeros(top.shape, bool)
    size = np.bincount(roots[seen], minlength=n * m)
    return seen & (roots == int(np.argmax(size)))


def _close(mask: np.ndarray, r: int) -> np.ndarray:
    """Morphological closing with a (2r+1)-square: fills gaps up to ``2r`` cells wide."""

    def shift_any(x, op):
        out = x.copy()
        for da in range(-r, r + 1):
            for db in range(-r, r + 1):
                s = np.zeros_like(x) if op == "or" else np.ones_like(x)
                n, m = x.shape
                s[max(da, 0) : n + min(da, 0), max(db, 0) : m + min(db, 0)] = x[
                    max(-da, 0) : n + min(-da, 0), max(-db, 0) : m + min(-db, 0)
                ]
                out = (out | s) if op == "or" else (out & s)
        return out

    return shift_any(shift_any(mask, "or"), "and")


def _pieces(mask: np.ndarray) -> list[np.ndarray]:
    """The 4-connected pieces of ``mask``, each as a mask."""
    label = np.full(mask.shape, -1, int)
    out: list[np.ndarray] = []
    n, m = mask.shape
    for start in zip(*np.nonzero(mask)):
        if label[start] >= 0:
            continue
        k = len(out)
        label[start] = k
        queue = deque([start])
        while queue:
            a, b = queue.popleft()
            for c, d in ((a + 1, b), (a - 1, b), (a, b + 1), (a, b - 1)):
                if 0 <= c < n and 0 <= d < m and mask[c, d] and label[c, d] < 0:
                    label[c, d] = k
                    queue.append((c, d))
        out.append(label == k)
    return out


def _describe(piece, seen, top, surface, u_m, v_m, area_cm2) -> dict:
    """What an absent piece is: not seen, seen below the surface around it, or above it."""
    uu, vv = np.meshgrid(u_m, v_m, indexing="ij")
    inner = piece & seen
    if inner.sum() < 0.5 * piece.sum():
        kind = "unseen"
    else:
        rim = dilate(piece, disc_offsets(0.015)) & surface & ~piece
        rim = rim if rim.any() else surface
        kind = "below" if np.median(top[inner]) < np.median(top[rim]) else "above"
    return {
        "kind": kind,
        "area_cm2": area_cm2,
        "u_m": [float(uu[piece].min()), float(uu[piece].max())],
        "v_m": [float(vv[piece].min()), float(vv[piece].max())],
    }
