"""Where the estimator's error sits: by phase of the skill, by pattern, by power level.

A planned skill has four phases (:mod:`tmskills.skills.planner`): the approach (the pad
descends and presses, ``t < APPROACH_S``), the minimum-jerk speed-up (``RAMP_S``), the
steady wipe, and the slow-down (the last ``RAMP_S``). For each phase the table gives its
share of the steps, of the energy and of the absolute error, the signed error as a share
of the energy (what it adds to the energy budget's error) and the relative error of the
power over its active steps (|P| >= ``ACTIVE_THRESHOLD_W``, the ``mape_active`` metric).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from tmskills.io import atomic_write
from tmskills.learn.estimator import EnergyEstimator
from tmskills.learn.metrics import ACTIVE_THRESHOLD_W
from tmskills.skills.planner import APPROACH_S, RAMP_S

PHASES = ("approach", "speed-up", "steady", "slow-down")


def step_errors(estimator: EnergyEstimator, df: pd.DataFrame) -> pd.DataFrame:
    """One row per step: skill, pattern, time (s), time to the end (s), phase, label and
    prediction (W)."""
    pred = estimator.predict_power_frame(df)
    t = df["t_s"].to_numpy(float)
    t_end = df.groupby("skill_id", sort=False, observed=True)["t_s"].transform("max").to_numpy()
    phase = np.select(
        [t < APPROACH_S, t < APPROACH_S + RAMP_S, t_end - t < RAMP_S], PHASES[:2] + PHASES[3:], default=PHASES[2]
    )
    return pd.DataFrame(
        {
            "skill_id": df["skill_id"].astype(str).to_numpy(),
            "pattern": df["pattern"].astype(str).to_numpy(),
            "t_s": t,
            "to_end_s": t_end - t,
            "phase": phase,
            "power_w": df["power_w"].to_numpy(float),
            "pred_w": pred.to_numpy(),
        }
    )


def phase_table(steps: pd.DataFrame) -> pd.DataFrame:
    """Per phase: shares of steps, energy and absolute error; bias and active MAPE (%)."""
    err = steps["pred_w"] - steps["power_w"]
    energy = steps["power_w"].abs().sum()
    rows = []
    for name in PHASES:
        sel = steps["phase"] == name
        active = sel & (steps["power_w"].abs() >= ACTIVE_THRESHOLD_W)
        rows.append(
            {
                "phase": name,
                "steps_pct": 100 * sel.mean(),
                "energy_pct": 100 * steps.loc[sel, "power_w"].abs().sum() / energy,
                "abs_error_pct": 100 * err[sel].abs().sum() / err.abs().sum(),
                "bias_pct_of_energy": 100 * err[sel].sum() / energy,
                "mape_active": 100 * float((err[active].abs() / steps.loc[active, "power_w"].abs()).mean()),
            }
        )
    return pd.DataFrame(rows)


def plot_breakdown(steps: pd.DataFrame, skills: pd.DataFrame, path, title: str = "") -> Path:
    """Three panels: error and power over the skill's time, relative error by power level,
    MAPE_sum by pattern (``skills``: the per-skill rows of :func:`evaluate.per_skill`)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    fig = Figure(figsize=(12, 3.6), layout="constrained")
    ax_t, ax_p, ax_s = fig.subplots(1, 3)
    err = (steps["pred_w"] - steps["power_w"]).abs()
    by_t = pd.DataFrame({"t": (steps["t_s"] // 0.1) * 0.1, "err": err, "p": steps["power_w"].abs()}).groupby("t")
    n = by_t.size()
    keep = n >= 0.2 * n.max()  # bins that most skills reach
    ax_t.plot(by_t["p"].mean()[keep], label="mean |P| (label)")
    ax_t.plot(by_t["err"].mean()[keep], label="mean |error|")
    for x in (APPROACH_S, APPROACH_S + RAMP_S):
        ax_t.axvline(x, color="grey", lw=0.6, ls=":")
    ax_t.set(xlabel="time since the skill's start (s)", ylabel="W", title="over the skill")
    ax_t.legend(fontsize=8)

    edges = np.array([ACTIVE_THRESHOLD_W, 0.1, 0.2, 0.4, 0.8, 1.6, np.inf])
    level = pd.cut(steps["power_w"].abs(), edges, right=False)
    rel = (100 * err / steps["power_w"].abs()).groupby(level, observed=True).mean()
    ax_p.bar(range(len(rel)), rel.to_numpy())
    ax_p.set_xticks(range(len(rel)), [f"{iv.left:g}–{iv.right:g}" for iv in rel.index], fontsize=7)
    ax_p.set(xlabel="|P| of the label (W)", ylabel="mean |error| / |P| (%)", title="by power level (active steps)")

    patterns = sorted(skills["pattern"].unique())
    ax_s.boxplot([skills.loc[skills["pattern"] == p, "mape_sum"] for p in patterns])
    ax_s.set_xticks(range(1, len(patterns) + 1), patterns)
    ax_s.set(ylabel="MAPE_sum (%)", title="energy budget error by pattern")
    if title:
        fig.suptitle(title)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    return Path(path)
