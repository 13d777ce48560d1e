"""The safety experiments' report: the settings a run used and its tables beside the paper's."""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from tmskills.morph.schedule import EnergySchedule


def schedule_settings(options: dict) -> dict:
    """Every setting of the learned schedule the run used, defaults included (JSON-ready)."""
    schedule = EnergySchedule(np.zeros(1), **options)
    out = {}
    for f in fields(EnergySchedule):
        if f.name == "step_energy_j":
            continue
        value = getattr(schedule, f.name)
        if f.name == "contact_watch":
            value = None if value is None else {g.name: getattr(value, g.name) for g in fields(value)}
        out[f.name] = value
    return out


def _pm(row, key, digits=2, brackets_max=False):
    if row is None or row.get(key) is None:
        return "–"
    std = row.get(f"{key}_std")
    text = f"{row[key]:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")
    if brackets_max and row.get(f"{key}_max") is not None:
        text += f" [{row[f'{key}_max']:.{digits}f}]"
    return text


def markdown_tables(result: dict) -> str:
    """The result tables (mean ± std over seeds; [max]) with the paper's figures beside ours."""
    lines = [
        "Tracking (curved, f_d = 5 N):",
        "",
        "| budget | force RMSE (N) | contact ratio | completed | valve shut (ticks) | energy drawn (J) "
        "| held in tank (mJ) | halted |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in result["tracking"].items():
        lines.append(
            f"| {name} | {_pm(row, 'force_rmse')} | {_pm(row, 'contact_ratio')} | "
            f"{_pm(row, 'completed')} | {_pm(row, 'valve_shut_ratio')} | {_pm(row, 'energy_drawn_j')} | "
            f"{_pm(row, 'held_mj', 1)} | {row.get('halted_rate', 0):.2f} |"
        )
    paper = result["paper"]["contact_loss"]
    if result.get("contact_loss"):
        lines += [
            "",
            "Contact loss, the paper's experiment (planar_dropoff, board 12 cm):",
            "",
            "| budget | fall (cm) | fall beyond pressing (cm) | peak force on board (N) | hit (rate) "
            "| halted after loss (ms) | sinking at end (cm/s) | paper: fall, force, hit |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, row in result["contact_loss"].items():
            p = paper.get(name)
            ref = (
                "–"
                if p is None
                else (
                    f"{p['fall_cm']:.2f} cm, "
                    f"{'–' if p['peak_force_n'] is None else p['peak_force_n']} N, "
                    f"{'hit' if p['hit'] else 'no hit'}"
                )
            )
            lines.append(
                f"| {name} | {_pm(row, 'fall_cm')} | {_pm(row, 'fall_beyond_cm')} | "
                f"{_pm(row, 'peak_force_n')} | {row['hit_rate']:.2f} | "
                f"{_pm(row, 'halt_after_loss_ms', 1)} | {_pm(row, 'descent_at_end_cm_s')} | {ref} |"
            )
    scenarios = result.get("scenarios") or {}
    if scenarios:
        budgets = list(next(iter(scenarios.values())))
        lines += [
            "",
            "Fall after contact loss beyond the pressing depth, cm, mean ± std [max] over seeds:",
            "",
            "| scenario | " + " | ".join(budgets) + " |",
            "|---" * (len(budgets) + 1) + "|",
        ]
        for name, rows in scenarios.items():
            lines.append(f"| {name} | " + " | ".join(_pm(rows[b], "fall_beyond_cm", 2, True) for b in budgets) + " |")
        lines += [
            "",
            "Peak touch force below the plane (N, mean ± std) / hit rate:",
            "",
            "| scenario | " + " | ".join(budgets) + " |",
            "|---" * (len(budgets) + 1) + "|",
        ]
        for name, rows in scenarios.items():
            lines.append(
                f"| {name} | "
                + " | ".join(f"{_pm(rows[b], 'peak_force_n', 1)} / {rows[b]['hit_rate']:.2f}" for b in budgets)
                + " |"
            )
    ordinary = result.get("ordinary")
    if ordinary:
        lines += [
            "",
            f"Ordinary wipes ({result.get('ordinary_source', '')}):",
            "",
            "| budget | stopped by the watch | completed (min) | force RMSE (N) | held in tank (mJ) | refill (J) |",
            "|---|---|---|---|---|---|",
        ]
        for name, row in ordinary.items():
            lines.append(
                f"| {name} | {row['false_stops']} / {row['seeds']} | {_pm(row, 'completed')} "
                f"({row['completed_min']:.2f}) | {_pm(row, 'force_rmse')} | {_pm(row, 'held_mj', 2)} | "
                f"{_pm(row, 'refilled_j', 3)} |"
            )
        learned = ordinary.get("learned", {})
        if "force_rmse_vs_high" in learned:
            lines.append(
                f"\nlearned force RMSE / high: {learned['force_rmse_vs_high']:.3f}; lowest f_n/f_d "
                f"after arming: {learned.get('min_force_ratio_min', float('nan')):.3f}; longest run of "
                f"ticks meeting the watch's rule: {learned.get('longest_rule_ticks_max')}"
            )
    cal = result.get("calibration")
    if cal:
        conf = "" if not cal.get("confidence") else f" with {100 * cal['confidence']:g} % confidence"
        lines += [
            "",
            f"Calibrated margin: {100 * cal['level']:g} % bound{conf} E_true <= "
            f"{cal['ratio_bound']:.4f} E_pred (margin {100 * cal['margin']:+.2f} %) from "
            f"{cal.get('calibration_n_skills')} val skills; test coverage "
            f"{100 * cal['coverage']:.1f} % of {cal['n_skills']} skills",
        ]
        within = result.get("ordinary_within_bound")
        if within:
            lines.append(
                f"ordinary wipes within the bound in simulation: {100 * within['fraction']:.1f} % "
                f"of {within['n_skills']}"
            )
    watch = result.get("watch")
    if watch:
        lines += [
            "",
            "Contact watch under F/T noise (learned schedule):",
            "",
            "| noise std (N) | false stops | lowest f_n/f_d | fall beyond (cm) [max] | halted after loss (ms) [max] |",
            "|---|---|---|---|---|",
        ]
        for sigma, row in watch["noise"].items():
            o = row.get("ordinary", {})
            falls = "; ".join(
                f"{n}: {r['fall_beyond_cm']:.2f} [{r['fall_beyond_cm_max']:.2f}]"
                for n, r in row.items()
                if n != "ordinary"
            )
            lats = "; ".join(
                f"{n}: {r['halt_after_loss_ms']:.1f} [{r['halt_after_loss_ms_max']:.0f}]"
                for n, r in row.items()
                if n != "ordinary" and r["halt_after_loss_ms"] is not None
            )
            lines.append(
                f"| {sigma} | {o.get('false_stops', '–')} / {o.get('n', '–')} | "
                f"{o.get('min_force_ratio_min') or float('nan'):.3f} | {falls} | {lats} |"
            )
        lines += [
            "",
            "Contact watch with latency (fall beyond pressing, cm, mean [max]; hit rate):",
            "",
            "| latency (ms) | scenario | learned | high 200 J + watch |",
            "|---|---|---|---|",
        ]
        for ms, row in watch["latency"].items():
            for name, r in row.items():
                lines.append(
                    f"| {ms} | {name} | {r['learned']['fall_beyond_cm']:.2f} "
                    f"[{r['learned']['fall_beyond_cm_max']:.2f}]; {r['learned']['hit_rate']:.2f} | "
                    f"{r['high_with_watch']['fall_beyond_cm']:.2f} "
                    f"[{r['high_with_watch']['fall_beyond_cm_max']:.2f}]; "
                    f"{r['high_with_watch']['hit_rate']:.2f} |"
                )
    return "\n".join(lines)
