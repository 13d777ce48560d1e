"""A picture of a plan: the scanned cloud and the planned pad paths, top view and 3D."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tmskills.io import atomic_write
from tmskills.skill import Skill

_COLOURS = ("tab:red", "black", "tab:orange", "tab:pink", "tab:brown", "tab:purple")


def plot_plan(
    cloud_m: np.ndarray, skills: list[Skill], path: str | Path, title: str = "", max_points: int = 1500
) -> Path:
    """Write a PNG of ``cloud_m`` (N x 3, world, m) with each skill's path; return its path."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    # A random (fixed-seed) subset: a strided one draws moire stripes on the scan grid.
    keep = np.random.default_rng(0).permutation(len(cloud_m))[:max_points]
    cloud = cloud_m[np.sort(keep)]
    fig = Figure(figsize=(9.0, 4.2), dpi=80, layout="tight")
    top = fig.add_subplot(1, 2, 1)
    side = fig.add_subplot(1, 2, 2, projection="3d")
    height_mm = cloud[:, 2] * 1000
    dots = top.scatter(cloud[:, 0], cloud[:, 1], c=height_mm, s=3, cmap="viridis", linewidths=0)
    side.scatter(cloud[:, 0], cloud[:, 1], cloud[:, 2], c=height_mm, s=1, cmap="viridis", linewidths=0, alpha=0.3)
    for k, skill in enumerate(skills):
        colour = _COLOURS[k % len(_COLOURS)]
        p = skill.position_m[skill.time_s >= skill.contact_start_s]
        top.plot(p[:, 0], p[:, 1], color=colour, lw=1.5)
        top.plot(p[0, 0], p[0, 1], "o", color=colour, ms=5)
        side.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, lw=2)
    top.set_aspect("equal")
    top.set_xlabel("x (m, away from the robot)")
    top.set_ylabel("y (m, robot's left)")
    top.set_title("top view (o = start of the wipe)")
    fig.colorbar(dots, ax=top, label="scanned height z (mm)", shrink=0.8)
    side.set_xlabel("x (m)")
    side.set_ylabel("y (m)")
    side.set_zlabel("z (m)")
    side.set_box_aspect((1, 1, 0.4))
    side.set_title("3D")
    fig.suptitle(title)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))
