"""Everything ``tmskills safety`` runs, in one call: the experiments, the coverage of the
calibrated margin, the contact watch under noise and latency, and their pictures.

The result is one JSON-ready dict (keys in :func:`run_suite`); :mod:`tmskills.morph.report`
turns it into the README's tables.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from tmskills.cell.surfaces import get_surface
from tmskills.control import ContactWatch
from tmskills.morph import experiments as ex
from tmskills.morph.figures import plot_coverage, plot_experiment, plot_fall

# The contact watch's robustness: F/T noise (std of white noise per 1 kHz tick, N) and latency
# (ticks = ms from the rule being met to the halt).
NOISE_N = (0.5, 1.0, 2.0)
LATENCY_MS = (10, 20, 50, 100)
ROBUSTNESS_SCENARIOS = ("dropoff_12cm_long", "sinking")


def run_suite(predict_power, *, seeds=(0, 1, 2), friction: float = 0.4, duration_s: float = 5.0,
              schedule_options: dict | None = None, ordinary: list | None = None,
              ordinary_source: str = "", ordinary_surface: str = ex.TRACKING_SURFACE,
              coverage: dict | None = None, calibration=None,
              scenarios=tuple(ex.SCENARIOS), noise_n=NOISE_N, latency_ms=LATENCY_MS,
              out: Path | None = None, log: Callable[[str], None] = lambda m: None) -> dict:
    """Run the safety experiments; write the plots under ``out`` (None: no plots)."""
    options = dict(schedule_options or {})
    watch = options.get("contact_watch", ContactWatch())
    plots = []
    log(f"tracking on {ex.TRACKING_SURFACE}, {len(seeds)} seed(s) ...")
    tracking = ex.run_tracking(predict_power, seeds, friction=friction, duration_s=duration_s,
                               schedule_options=options)
    if out is not None:
        plots.append(plot_experiment(tracking, out / "tracking.png",
                                     f"tracking, {ex.TRACKING_SURFACE}, f_d = {ex.FORCE_N:g} N, seed 0"))
    results = {}
    for name in scenarios:
        scenario = ex.SCENARIOS[name]
        log(f"contact loss: {name} ({scenario.description}), {len(seeds)} seed(s) ...")
        res = ex.run_scenario(scenario, predict_power, seeds, friction=friction, schedule_options=options)
        results[name] = res
        if out is not None:
            surface = get_surface(scenario.surface)
            plane = float(surface.center_m[2])
            lowered = surface.drop.depth_m if surface.drop is not None else None
            plots.append(plot_fall(res, out / f"fall_{name}.png", plane, surface.board_drop_m,
                                   f"{name}: {scenario.description}, seed 0", lowered))
            if name == "dropoff_12cm":
                plots.append(plot_experiment(res, out / "contact_loss.png",
                                             f"contact loss, {scenario.surface}, f_d = {ex.FORCE_N:g} N, seed 0"))
                plots.append(plot_fall(res, out / "contact_loss_fall.png", plane, surface.board_drop_m,
                                       "contact loss: pad height and touch force at 1 kHz, seed 0"))
    result = {"tracking": tracking.summary,
              "contact_loss": results["dropoff_12cm"].summary if "dropoff_12cm" in results else None,
              "scenarios": {n: r.summary for n, r in results.items()},
              "scenario_descriptions": {n: ex.SCENARIOS[n].description for n in results},
              "long_line_after_edge_s": min(ex.after_edge_s(ex.long_line_skill(s)) for s in seeds)}

    if ordinary:
        log(f"ordinary wipes: {len(ordinary)} {ordinary_source} ...")
        ordinary_res = ex.run_ordinary(predict_power, ordinary, friction=friction, schedule_options=options,
                                       surface=ordinary_surface)
        result["ordinary"] = ordinary_res.summary
        result["ordinary_source"] = ordinary_source
        result["ordinary_surface"] = ordinary_surface
        high = np.array([r["force_rmse"] for r in ordinary_res.per_seed["high"]], float)
        learned = np.array([r["force_rmse"] for r in ordinary_res.per_seed["learned"]], float)
        result["ordinary"]["learned"]["force_rmse_vs_high"] = float(learned.mean() / high.mean())
        result["held_energy_mj"] = {b: s["held_mj"] for b, s in ordinary_res.summary.items()}
        if calibration is not None:
            result["ordinary_within_bound"] = _within_bound(ordinary, ordinary_res, predict_power,
                                                            calibration)
    if coverage is not None:
        result["calibration"] = {k: v for k, v in coverage.items() if k != "ratios"}
        if out is not None and calibration is not None:
            plots.append(plot_coverage(calibration, coverage, out / "coverage.png"))

    if watch is not None and (noise_n or latency_ms):
        result["watch"] = _robustness(predict_power, seeds, friction, options, watch, ordinary,
                                      ordinary_surface, noise_n, latency_ms, log)
    result["plots"] = [str(p) for p in plots]
    return result


def _within_bound(skills, res, predict_power, calibration) -> dict:
    """The calibrated bound in simulation: how many ordinary wipes drew no more than
    ``ratio_bound * E_pred`` in total (with the 200 J tank: their unconstrained demand)."""
    inside = []
    for skill, row in zip(skills, res.per_seed["high"]):
        pred_j = float(np.sum(np.maximum(predict_power(skill)[1:], 0.0)) * skill.dt_s)
        inside.append(row["energy_drawn_j"] <= calibration.bound_j(pred_j))
    return {"level": calibration.level, "n_skills": len(inside), "fraction": float(np.mean(inside))}


def _robustness(predict_power, seeds, friction, options, watch, ordinary, ordinary_surface, noise_n,
                latency_ms, log) -> dict:
    out = {"settings": {k: getattr(watch, k) for k in watch.__dataclass_fields__}, "noise": {}, "latency": {}}
    for sigma in noise_n:
        log(f"contact watch with F/T noise {sigma:g} N ...")
        row = {}
        if ordinary:
            res = ex.run_ordinary(predict_power, ordinary, friction=friction, schedule_options=options,
                                  names=("learned",), ft_noise_n=sigma, surface=ordinary_surface)
            s = res.summary["learned"]
            row["ordinary"] = {k: s.get(k) for k in ("false_stops", "completed_min", "force_rmse",
                                                      "min_force_ratio_min", "longest_rule_ticks_max",
                                                      "longest_low_force_ticks_max")}
            row["ordinary"]["n"] = len(ordinary)
        for name in ROBUSTNESS_SCENARIOS:
            res = ex.run_scenario(name, predict_power, seeds, friction=friction, schedule_options=options,
                                  names=("learned",), ft_noise_n=sigma)
            row[name] = _loss_row(res.summary["learned"])
        out["noise"][f"{sigma:g}"] = row
    for ms in latency_ms:
        log(f"contact watch with {ms} ms latency ...")
        slow = replace(watch, latency_ticks=int(ms))
        row = {}
        for name in ROBUSTNESS_SCENARIOS:
            res = ex.run_scenario(name, predict_power, seeds, friction=friction,
                                  schedule_options={**options, "contact_watch": slow},
                                  names=("high", "learned"),
                                  budget_override=lambda b: replace(b, contact_watch=slow))
            row[name] = {"learned": _loss_row(res.summary["learned"]),
                         "high_with_watch": _loss_row(res.summary["high"])}
        out["latency"][str(ms)] = row
    return out


def _loss_row(s: dict) -> dict:
    return {k: s.get(k) for k in ("fall_beyond_cm", "fall_beyond_cm_max", "hit_rate", "peak_force_n",
                                  "halted_rate", "halt_after_loss_ms", "halt_after_loss_ms_max")}
