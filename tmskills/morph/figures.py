"""Figures of the safety experiments: force and tank energy per budget, the fall after contact
loss, and the calibrated margin's coverage."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tmskills.io import atomic_write
from tmskills.limits import PHYSICS_TICK_S
from tmskills.morph.experiments import ExperimentResult
from tmskills.plots import plot_traces


def plot_experiment(result: ExperimentResult, path: str | Path, title: str) -> Path:
    """Force, power and tank energy of the first seed, one line per budget."""
    names = list(result.traces)
    return plot_traces([result.traces[n] for n in names], names, path, title)


def plot_fall(
    result: ExperimentResult,
    path: str | Path,
    plane_z_m: float,
    board_drop_m: float | None,
    title: str = "",
    lowered_m: float | None = None,
) -> Path:
    """Pad-face height and touch force at 1 kHz after contact loss, one line per budget.

    A dot marks where the contact watch halted the skill; the dashed line is the board
    (``board_drop_m`` below the plane) or the lowered surface (``lowered_m``).
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    fig = Figure(figsize=(8, 5.5), layout="constrained")
    ax_z, ax_f = fig.subplots(2, 1, sharex=True)
    marked = False
    for name, ticks in result.ticks.items():
        t = np.arange(1, len(ticks["tcp_z_m"]) + 1) * PHYSICS_TICK_S
        depth_cm = 100.0 * (ticks["tcp_z_m"] - plane_z_m)
        (line,) = ax_z.plot(t, depth_cm, lw=1, label=name)
        ax_f.plot(t, ticks["touch_n"], lw=0.8, label=name, color=line.get_color())
        halted = np.flatnonzero(ticks.get("halted", np.zeros(0, bool)))
        if halted.size:
            ax_z.plot(t[halted[0]], depth_cm[halted[0]], "o", ms=5, color=line.get_color())
            marked = True
    if board_drop_m is not None:
        ax_z.axhline(-100.0 * board_drop_m, color="k", ls="--", lw=0.8, label="board")
    if lowered_m is not None:
        ax_z.axhline(-100.0 * lowered_m, color="k", ls=":", lw=0.8, label="lowered surface")
    if marked:
        ax_z.plot([], [], "o", ms=5, color="grey", label="the contact watch halts")
    ax_z.set(ylabel="pad face below surface plane (cm)")
    ax_f.set(ylabel="pad touch force, 1 kHz (N)", xlabel="time (s)")
    ax_z.legend(loc="lower left", fontsize=8)
    if title:
        ax_z.set_title(title, fontsize=10)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))


def plot_coverage(calibration, test_coverage: dict, path: str | Path) -> Path:
    """Left: the calibration (val) and test ratios E_true / E_pred with the bound; right: test
    coverage against the stated level for the bound at every level."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_h, ax_c = fig.subplots(1, 2)
    val, test = np.asarray(calibration.scores), np.asarray(test_coverage["ratios"])
    bins = np.linspace(
        min(val.min(), test.min() if test.size else 1.0), max(val.max(), test.max() if test.size else 1.0), 30
    )
    ax_h.hist(val, bins, alpha=0.6, label=f"val (calibration), n = {val.size}")
    ax_h.hist(test, bins, alpha=0.6, label=f"test, n = {test.size}")
    ax_h.axvline(
        calibration.ratio_bound,
        color="k",
        ls="--",
        label=f"{100 * calibration.level:g} % bound {calibration.ratio_bound:.3f}",
    )
    ax_h.set(xlabel=r"$E_{true} / E_{pred}$ per skill", ylabel="skills")
    ax_h.legend(fontsize=8)
    curve = [c for c in test_coverage["curve"] if c["coverage"] is not None]
    levels = np.array([c["level"] for c in curve])
    ax_c.plot([0.45, 1.0], [0.45, 1.0], color="grey", lw=0.8, label="coverage = level")
    ax_c.fill_between([0.45, 1.0], [0.43, 0.98], [0.47, 1.02], color="grey", alpha=0.15, label="± 2 points")
    if test.size and levels.size:
        n = test.size
        band = np.sqrt(levels * (1 - levels) / n)
        ax_c.errorbar(
            levels,
            [c["coverage"] for c in curve],
            yerr=band,
            fmt="o-",
            ms=4,
            label=f"test coverage (± binomial std, n = {n})",
        )
    ax_c.axvline(calibration.level, color="k", ls="--", lw=0.8)
    ax_c.set(
        xlabel="stated level", ylabel="fraction of test skills under the bound", xlim=(0.45, 1.0), ylim=(0.3, 1.02)
    )
    ax_c.legend(fontsize=8, loc="upper left")
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
