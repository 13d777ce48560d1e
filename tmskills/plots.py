"""Pictures people would rather look at than read: force, power and tank energy over time."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from tmskills.execute import Trace
from tmskills.io import atomic_write


def plot_traces(traces: Sequence[Trace], labels: Sequence[str], path: str | Path, title: str = "") -> Path:
    """Three stacked panels -- normal force, power drawn from the tank, tank energy."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    fig = Figure(figsize=(8, 7), layout="tight")
    axes = fig.subplots(3, 1, sharex=True)
    for trace, label in zip(traces, labels):
        n = trace.steps
        t = trace.time_s[:n]
        axes[0].plot(t, trace.normal_force_n[:n], lw=1, label=label)
        axes[1].plot(t, trace.power_w[:n], lw=1, label=label)
        axes[2].plot(t, trace.tank_energy_j[:n], lw=1, label=label)
        closed = (~trace.valve[:n]).nonzero()[0]
        if closed.size:
            axes[2].axvline(t[closed[0]], ls=":", color=axes[2].lines[-1].get_color())
    if traces:
        axes[0].axhline(traces[0].force_d_n, color="k", ls="--", lw=0.8, label="$f_d$")
        for ax in axes:
            ax.axvline(traces[0].contact_start_s, color="grey", lw=0.6, alpha=0.6)
    axes[0].set_ylabel("normal force (N)")
    axes[1].set_ylabel(r"tank power $\dot x^T f_{cntr} + \dot q^T \tau_{null}$ (W)")
    axes[2].set_ylabel("tank energy (J)")
    axes[2].set_xlabel("time (s)")
    axes[2].ticklabel_format(axis="y", useOffset=False)
    axes[0].legend(loc="upper right", fontsize=8)
    if title:
        axes[0].set_title(title)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
