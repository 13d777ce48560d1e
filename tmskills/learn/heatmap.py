"""Energy heat map: the predicted budget of a skill as a function of where on the surface it starts.

Paper, Sec. "Energy heat map": random skills of a fixed duration, speed and force are started
from a grid of points on the scanned surface and their energy is predicted; interpolated over
the surface, the map tells a planner where the same motion is cheap or dear (on the curved
panel the pressing direction and gravity meet the motion differently at every point).

The same shapes are used at every grid point (each drawn once from ``seed``, moved so that it
starts at the point), so the map shows the effect of the place, not of the draw. Where a
shape would leave the patch it is turned by a multiple of 90 degrees or mirrored about its
start; a point where no variant of any shape fits stays NaN.

:class:`EnergyMap` answers ``energy_at`` from the precomputed grid by bilinear interpolation
in the surface's (u, v) plane, in microseconds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from tmskills.io import atomic_write
from tmskills.skills.patterns import MARGIN_M, PatternPath, sample_path
from tmskills.skills.planner import RAMP_S, skill_from_path
from tmskills.skills.surface_model import scanned_surface

GRID = (10, 10)
_POOL = 4  # shapes drawn per skill wanted at a point, to choose fitting ones from
# Rotations by 0, 90, 180, 270 degrees, then the same after mirroring v: the shape variants.
_TURNS = [np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).round(12) for a in np.arange(4) * np.pi / 2]
_VARIANTS = _TURNS + [t @ np.diag([1.0, -1.0]) for t in _TURNS]


@dataclass
class EnergyMap:
    """Predicted energy (J) of skills started at each point of a regular (u, v) grid.

    Attributes:
        surface: name of the scanned surface.
        u_m, v_m: (nu,), (nv,) grid coordinates along the fitted plane's e_u, e_v (m).
        energy_j: pattern -> (nu, nv) mean predicted budget of the skills started there.
        origin_m, axes: the fitted plane (world frame), to project world points onto (u, v).
        settings: force, speed, duration, skills per point, seed the map was built with.
    """

    surface: str
    u_m: np.ndarray
    v_m: np.ndarray
    energy_j: dict[str, np.ndarray]
    origin_m: np.ndarray
    axes: np.ndarray
    settings: dict = field(default_factory=dict)

    @classmethod
    def build(
        cls,
        estimator,
        surface_name: str,
        pattern: str | tuple[str, ...] = "random",
        grid: tuple[int, int] = GRID,
        *,
        force_n: float = 5.0,
        speed_m_s: float = 0.05,
        duration_s: float = 3.0,
        skills_per_point: int = 2,
        friction: float = 0.4,
        seed: int = 0,
        batch_size: int = 64,
        backend=None,
    ) -> EnergyMap:
        """Plan the skills at every grid point and predict their energy in batches.

        ``friction`` is the mu written into each skill (read only by an estimator trained
        with ``--friction-input``); ``duration_s`` is the wipe's length after the approach.
        Planning is most of the cost (~70 ms a skill); a ``backend`` of
        :mod:`tmskills.data.backends` plans the grid's rows in parallel (local processes or
        Ray tasks), the same skills in the same order, so the map is the same.
        """
        model = scanned_surface(surface_name)
        (u0, u1), (v0, v1) = model.extent_uv
        bounds = np.array([[u0 + MARGIN_M, u1 - MARGIN_M], [v0 + MARGIN_M, v1 - MARGIN_M]])
        u = np.linspace(bounds[0, 0], bounds[0, 1], grid[0])
        v = np.linspace(bounds[1, 0], bounds[1, 1], grid[1])
        length_m = speed_m_s * (duration_s - RAMP_S)
        names = (pattern,) if isinstance(pattern, str) else tuple(pattern)
        rows = [
            _Row(
                surface_name,
                name,
                i,
                float(u[i]),
                v,
                _shapes(name, seed, bounds, length_m, skills_per_point * _POOL),
                bounds,
                skills_per_point,
                length_m,
                force_n,
                speed_m_s,
                friction,
            )
            for name in names
            for i in range(len(u))
        ]
        planned = {(r.pattern, r.i): r.skills for r in (backend.run if backend else map)(_plan_row, rows)}
        energy = {}
        for name in names:
            skills, owner = [], []
            for i in range(len(u)):
                for j, skill in planned[(name, i)]:
                    skills.append(skill)
                    owner.append((i, j))
            total = np.zeros((len(u), len(v)))
            count = np.zeros((len(u), len(v)))
            if skills:
                _, budgets = estimator.predict_energy(skills, batch_size)
                np.add.at(total, tuple(np.array(owner).T), budgets)
                np.add.at(count, tuple(np.array(owner).T), 1)
            with np.errstate(invalid="ignore"):
                energy[name] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        settings = {
            "force_n": force_n,
            "speed_m_s": speed_m_s,
            "duration_s": duration_s,
            "skills_per_point": skills_per_point,
            "friction": friction,
            "seed": seed,
        }
        return cls(surface_name, u, v, energy, model.origin_m.copy(), model.axes.copy(), settings)

    def to_uv(self, point) -> tuple[float, float]:
        """(u, v) of a world point (3,) projected onto the fitted plane, or a (u, v) pair as is."""
        p = np.asarray(point, float)
        if p.shape == (2,):
            return float(p[0]), float(p[1])
        uv = (p - self.origin_m) @ self.axes[:, :2]
        return float(uv[0]), float(uv[1])

    def energy_at(self, point, pattern: str = "random") -> float:
        """Predicted energy (J) of a ``pattern`` skill starting at ``point`` (world (3,) or (u, v)).

        Bilinear between the four surrounding grid points; NaN outside the grid.
        """
        u, v = self.to_uv(point)
        grid = self.energy_j[pattern]
        fu = _fraction(self.u_m, u)
        fv = _fraction(self.v_m, v)
        if fu is None or fv is None:
            return float("nan")
        (i, a), (j, b) = fu, fv
        return float(
            (1 - a) * ((1 - b) * grid[i, j] + b * grid[i, j + 1])
            + a * ((1 - b) * grid[i + 1, j] + b * grid[i + 1, j + 1])
        )

    def energy_on(self, u_m: np.ndarray, v_m: np.ndarray, pattern: str = "random") -> np.ndarray:
        """``energy_at`` for arrays of (u, v), vectorised (for pictures)."""
        u_m, v_m = np.broadcast_arrays(np.asarray(u_m, float), np.asarray(v_m, float))
        grid = self.energy_j[pattern]
        ui, ua = _fractions(self.u_m, u_m)
        vi, vb = _fractions(self.v_m, v_m)
        out = (1 - ua) * ((1 - vb) * grid[ui, vi] + vb * grid[ui, vi + 1]) + ua * (
            (1 - vb) * grid[ui + 1, vi] + vb * grid[ui + 1, vi + 1]
        )
        outside = (u_m < self.u_m[0]) | (u_m > self.u_m[-1]) | (v_m < self.v_m[0]) | (v_m > self.v_m[-1])
        return np.where(outside, np.nan, out)

    def save(self, path) -> Path:
        """One ``.npz`` file (no pickles)."""
        arrays: dict[str, Any] = {f"energy_j/{k}": g for k, g in self.energy_j.items()}

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(
                    f,
                    u_m=self.u_m,
                    v_m=self.v_m,
                    origin_m=self.origin_m,
                    axes=self.axes,
                    meta=np.array(json.dumps({"surface": self.surface, "settings": self.settings})),
                    **arrays,
                )

        return atomic_write(path, write)

    @classmethod
    def load(cls, path) -> EnergyMap:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            energy = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("energy_j/")}
            return cls(meta["surface"], z["u_m"], z["v_m"], energy, z["origin_m"], z["axes"], meta["settings"])


@dataclass(frozen=True)
class _Row:
    """The skills of one grid row (fixed u) of one pattern: a unit of parallel planning."""

    surface: str
    pattern: str
    i: int
    u: float
    v: np.ndarray
    shapes: list
    bounds: np.ndarray
    per_point: int
    length_m: float
    force_n: float
    speed_m_s: float
    friction: float
    skills: list = field(default_factory=list)  # (j, Skill), filled by _plan_row


def _plan_row(row: _Row) -> _Row:
    model = scanned_surface(row.surface)  # cached per process
    skills = [
        (
            j,
            skill_from_path(
                model,
                PatternPath(row.pattern, uv, row.length_m, {}),
                row.force_n,
                row.speed_m_s,
                meta={"surface": row.surface, "friction": row.friction},
            ),
        )
        for j, v in enumerate(row.v)
        for uv in _fitting((row.u, v), row.shapes, row.bounds, row.per_point)
    ]
    return replace(row, shapes=[], skills=skills)


def _fraction(grid: np.ndarray, x: float):
    """(cell index, fraction in the cell) of ``x`` on a regular grid; None outside it."""
    if not grid[0] <= x <= grid[-1]:
        return None
    step = (grid[-1] - grid[0]) / (len(grid) - 1)
    i = min(int((x - grid[0]) / step), len(grid) - 2)
    return i, (x - grid[0]) / step - i


def _fractions(grid: np.ndarray, x: np.ndarray):
    step = (grid[-1] - grid[0]) / (len(grid) - 1)
    t = (x - grid[0]) / step
    i = np.clip(np.floor(t).astype(int), 0, len(grid) - 2)
    return i, t - i


def _shapes(pattern: str, seed: int, bounds: np.ndarray, length_m: float, n: int) -> list:
    """``n`` paths of ``pattern`` drawn from ``seed``, each shifted to start at (0, 0)."""
    rng = np.random.default_rng(seed)
    bounds_uv = cast("tuple[tuple[float, float], tuple[float, float]]", tuple(map(tuple, bounds)))
    return [(p.uv - p.uv[0]) for p in (sample_path(pattern, rng, bounds_uv, length_m) for _ in range(n))]


def _fitting(start_uv, shapes: list, bounds: np.ndarray, n: int) -> list[np.ndarray]:
    """Up to ``n`` shapes moved to ``start_uv``, each in the first variant that stays inside."""
    out = []
    for shape in shapes:
        for m in _VARIANTS:
            uv = np.asarray(start_uv) + shape @ m.T
            if np.all(uv >= bounds[:, 0]) and np.all(uv <= bounds[:, 1]):
                out.append(uv)
                break
        if len(out) == n:
            break
    return out


def plot_heatmap(energy_map: EnergyMap, path, pattern: str = "random", resolution: int = 80) -> Path:
    """The map drawn over the fitted surface (3-D view) and from above (with grid points)."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    model = scanned_surface(energy_map.surface)
    u = np.linspace(energy_map.u_m[0], energy_map.u_m[-1], resolution)
    v = np.linspace(energy_map.v_m[0], energy_map.v_m[-1], resolution)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    e = energy_map.energy_on(uu, vv, pattern)
    xyz = model.point(uu, vv)
    lo, hi = np.nanmin(e), np.nanmax(e)
    norm = Normalize(lo, hi if hi > lo else lo + 1e-9)
    cmap = colormaps["viridis"]

    fig = Figure(figsize=(11, 4.6), layout="constrained")
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.plot_surface(
        xyz[..., 0],
        xyz[..., 1],
        xyz[..., 2],
        facecolors=cmap(norm(e)),
        rstride=1,
        cstride=1,
        linewidth=0,
        antialiased=False,
        shade=False,
    )
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title=f"{energy_map.surface}: over the surface")
    ax3.locator_params(axis="z", nbins=3)
    ax3.set_box_aspect((np.ptp(xyz[..., 0]), np.ptp(xyz[..., 1]), max(np.ptp(xyz[..., 2]), 0.05)))
    ax = fig.add_subplot(1, 2, 2)
    mesh = ax.pcolormesh(uu, vv, e, cmap=cmap, norm=norm, shading="gouraud")
    gu, gv = np.meshgrid(energy_map.u_m, energy_map.v_m, indexing="ij")
    ax.plot(gu.ravel(), gv.ravel(), "k.", ms=2)
    height = model.height(uu, vv)[0]
    if np.ptp(height) > 1e-4:
        ax.contour(uu, vv, height, levels=8, colors="w", linewidths=0.5, alpha=0.7)
    ax.set(xlabel="u (m)", ylabel="v (m)", aspect="equal", title="from above (dots: skill starts)")
    s = energy_map.settings
    fig.colorbar(mesh, ax=ax, label=f"predicted energy of a {pattern} skill (J)")
    fig.suptitle(
        f"{s.get('duration_s')} s at {s.get('speed_m_s')} m/s, f_d = {s.get('force_n')} N, "
        f"{s.get('skills_per_point')} skills per point"
    )
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    return Path(path)
