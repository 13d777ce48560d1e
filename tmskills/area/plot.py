"""The picture of a job: the plan over the heat map, and what happened (coverage, halts, re-plans)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tmskills.area.coverage import CELL_M
from tmskills.area.lane_map import lane_key
from tmskills.io import atomic_write

_MARK_STYLE = {
    "loss": ("tab:red", "x"),
    "miss": ("tab:purple", "v"),
    "given up": ("tab:gray", None),
    "refused": ("tab:olive", "s"),
}


def plot_job(job, path, title: str | None = None) -> Path:
    """Left: the first plan's strokes over the map's price of a lane per metre. Right: wiped
    cells, the reachable region's outline, keep-out marks, halts and misses, the pad's path
    (wiping / approach / transit / retreat) and the strokes of every re-plan (dashed)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    grid, emap = job.grid, job.energy_map
    fig = Figure(figsize=(12, 5.6), layout="constrained")
    ax0, ax1 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    axis = job.plan_history[0][1] and job.initial_plan["orientation"] or "v"
    uu, vv = np.meshgrid(
        np.linspace(emap.u_m[0], emap.u_m[-1], 60), np.linspace(emap.v_m[0], emap.v_m[-1], 60), indexing="ij"
    )
    speed = job.initial_plan["speed_m_s"]
    price = emap.energy_on(uu, vv, lane_key(axis, speed)) / emap.settings.get("length_m", 0.1)
    mesh = ax0.pcolormesh(uu, vv, price, cmap="viridis", shading="gouraud")
    fig.colorbar(mesh, ax=ax0, label=f"map: energy of a stroke along {axis} at {speed:g} m/s (J/m)")
    for i, p in enumerate(job.plan_history[0][1]):
        ax0.plot(p[:, 0], p[:, 1], "w-", lw=1.2)
        ax0.plot(*p[0], "wo", ms=4)
        ax0.annotate(str(i + 1), p[0], color="w", fontsize=8, xytext=(3, 3), textcoords="offset points")
    _outline(ax0, grid.in_region, grid, "w", "region")
    ax0.set(
        title=f"plan: {len(job.plan_history[0][1])} strokes along {axis} at {speed:g} m/s",
        xlabel="u (m)",
        ylabel="v (m)",
        aspect="equal",
    )

    ext = (grid.u_m[0] - CELL_M / 2, grid.u_m[-1] + CELL_M / 2, grid.v_m[0] - CELL_M / 2, grid.v_m[-1] + CELL_M / 2)
    shade = np.where(grid.covered, 2, np.where(grid.reachable, 1, 0)).T
    ax1.imshow(shade, origin="lower", extent=ext, cmap="Greens", vmin=0, vmax=2.5, interpolation="nearest")
    if grid.given_up.any():
        ax1.contourf(
            grid.u_m, grid.v_m, grid.given_up.T.astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"]
        )
        ax1.plot([], [], color="gray", lw=4, alpha=0.5, label="given up (hatched)")
    if grid.absent.any():  # what the scan shows absent: a boundary of the region before planning
        ax1.contourf(grid.u_m, grid.v_m, grid.absent.T.astype(float), levels=[0.5, 1.5], colors=["0.55"])
        ax1.plot([], [], color="0.55", lw=4, label="absent in the scan")
    _outline(ax1, grid.reachable, grid, "k", "reachable")
    trail = np.array(job.trail.uv) if job.trail.uv else np.zeros((0, 2))
    phases = np.array(job.trail.phase)
    styles: tuple[tuple[str, dict[str, Any]], ...] = (
        ("wipe", dict(color="tab:blue", lw=0.6)),
        ("approach", dict(color="tab:cyan", lw=0.8)),
        ("transit", dict(color="tab:orange", lw=0.6, ls=":")),
        ("retreat", dict(color="tab:red", lw=1.5)),
    )
    for phase, style in styles:
        pts = np.where((phases == phase)[:, None], trail, np.nan) if len(trail) else trail
        if len(pts):
            ax1.plot(pts[:, 0], pts[:, 1], label=phase, **style)
    for _reason, paths in job.plan_history[1:]:
        for p in paths:
            ax1.plot(p[:, 0], p[:, 1], "--", color="tab:brown", lw=0.7, alpha=0.6)
    if len(job.plan_history) > 1:
        ax1.plot([], [], "--", color="tab:brown", lw=0.7, label="re-planned strokes")
    seen = set()
    for m in grid.marks:
        if m.radius_m <= CELL_M / 2:
            continue  # given-up cells: hatched above
        color, marker = _MARK_STYLE.get(m.kind, ("k", "o"))
        for p in m.points_uv:
            ax1.add_patch(Circle(p, m.radius_m, fill=False, ec=color, lw=0.8, alpha=0.7))
        if marker:
            ax1.plot(
                *m.points_uv[0], marker=marker, color=color, ms=8, ls="none", label=None if m.kind in seen else m.kind
            )
        seen.add(m.kind)
    cov = grid.coverage()
    s = job.summary()
    ax1.set(
        title=f"wiped {100 * cov['coverage_of_reachable']:.1f} % of reachable, {s['halts']} halts, "
        f"{s['misses']} misses, {s['hits']} hits",
        xlabel="u (m)",
        ylabel="v (m)",
        aspect="equal",
        xlim=ext[:2],
        ylim=ext[2:],
    )
    ax1.legend(loc="upper left", fontsize=7, bbox_to_anchor=(1.0, 1.0))
    if title:
        fig.suptitle(title)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    return Path(path)


def _outline(ax, mask, grid, color, label):
    if mask.any() and not mask.all():
        ax.contour(grid.u_m, grid.v_m, mask.T.astype(float), levels=[0.5], colors=color, linewidths=0.8)
    elif mask.all():
        ax.add_patch(
            __import__("matplotlib.patches", fromlist=["Rectangle"]).Rectangle(
                (grid.u_m[0], grid.v_m[0]), np.ptp(grid.u_m), np.ptp(grid.v_m), fill=False, ec=color, lw=0.8
            )
        )
