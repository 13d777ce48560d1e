"""The safety experiments' report: the settings a run used and its tables beside the paper's."""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from tmskills.morph.schedule import EnergySchedule


def schedule_settings(options: dict) -> dict:
    """Every setting of the learned schedule the run used, defaults included."""
    schedule = EnergySchedule(np.zeros(1), **options)
    return {f.name: getattr(schedule, f.name) for f in fields(EnergySchedule) if f.name != "step_energy_j"}


def markdown_tables(result: dict) -> str:
    """The two result tables (mean ± std over seeds) with the paper's figures beside ours."""
    def pm(row, key, digits=2):
        if row.get(key) is None:
            return "–"
        std = row.get(f"{key}_std")
        return f"{row[key]:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")

    lines = ["| budget | force RMSE (N) | contact ratio | completed | valve shut (ticks) | energy drawn (J) |",
             "|---|---|---|---|---|---|"]
    for name, row in result["tracking"].items():
        lines.append(f"| {name} | {pm(row, 'force_rmse')} | {pm(row, 'contact_ratio')} | "
                     f"{pm(row, 'completed')} | {pm(row, 'valve_shut_ratio')} | {pm(row, 'energy_drawn_j')} |")
    lines += ["", "| budget | fall (cm) | peak force on board (N) | hit (rate) | sinking at end (cm/s) "
                  "| paper: fall, force, hit |", "|---|---|---|---|---|---|"]
    for name, row in result["contact_loss"].items():
        paper = result["paper"]["contact_loss"].get(name)
        ref = "–" if paper is None else (f"{paper['fall_cm']:.2f} cm, "
                                        f"{'–' if paper['peak_force_n'] is None else paper['peak_force_n']} N, "
                                        f"{'hit' if paper['hit'] else 'no hit'}")
        lines.append(f"| {name} | {pm(row, 'fall_cm')} | {pm(row, 'peak_force_n')} | "
                     f"{row['hit_rate']:.2f} | {pm(row, 'descent_at_end_cm_s')} | {ref} |")
    return "\n".join(lines)
