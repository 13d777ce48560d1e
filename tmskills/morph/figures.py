"""Figures of the safety experiments: force and tank energy per budget, and the fall after contact loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tmskills.io import atomic_write
from tmskills.morph.experiments import ExperimentResult
from tmskills.plots import plot_traces


def plot_experiment(result: ExperimentResult, path: str | Path, title: str) -> Path:
    """Force, power and tank energy of the first seed, one line per budget."""
    names = list(result.traces)
    return plot_traces([result.traces[n] for n in names], names, path, title)


def plot_fall(result: ExperimentResult, path: str | Path, plane_z_m: float, board_drop_m: float,
              title: str = "") -> Path:
    """Pad-face height and touch force at 1 kHz after contact loss, one line per budget."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    fig = Figure(figsize=(8, 5), layout="constrained")
    ax_z, ax_f = fig.subplots(2, 1, sharex=True)
    for name, ticks in result.ticks.items():
        t = np.arange(1, len(ticks["tcp_z_m"]) + 1) * 1e-3
        ax_z.plot(t, 100.0 * (ticks["tcp_z_m"] - plane_z_m), lw=1, label=name)
        ax_f.plot(t, ticks["touch_n"], lw=0.8, label=name)
    ax_z.axhline(-100.0 * board_drop_m, color="k", ls="--", lw=0.8, label="board")
    ax_z.set(ylabel="pad face below surface plane (cm)")
    ax_f.set(ylabel="pad touch force, 1 kHz (N)", xlabel="time (s)")
    ax_z.legend(loc="lower left", fontsize=8)
    if title:
        ax_z.set_title(title)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
