"""Everything ``tmskills safety`` runs, in one call: the experiments, the coverage of the
calibrated margin, the contact watch under noise and latency, and their pictures.

:func:`run_safety` starts from a trained model (its checkpoint, its stored calibration, a
dataset's splits); :func:`run_suite` from any power predictor. The result is one JSON-ready
dict (keys in :func:`run_suite`); :mod:`tmskills.morph.report` turns it into the tables of
``docs/safety.md``.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tmskills.cell.surfaces import get_surface
from tmskills.control import ContactWatch
from tmskills.errors import UserError
from tmskills.learn.checkpoint import model_file
from tmskills.morph import calibration as cal
from tmskills.morph import experiments as ex
from tmskills.morph.figures import plot_coverage, plot_experiment, plot_fall
from tmskills.morph.report import schedule_settings

# The contact watch's robustness: F/T noise (std of white noise per 1 kHz tick, N) and latency
# (ticks = ms from the rule being met to the halt).
NOISE_N = (0.5, 1.0, 2.0)
LATENCY_MS = (10, 20, 50, 100)
ROBUSTNESS_SCENARIOS = ("dropoff_12cm_long", "sinking")
PEAK_FORCE = (
    "max of the pad's touch sensor over the 1 kHz ticks in which the pad touched "
    "anything more than 1 cm below the wiped plane"
)


@dataclass(frozen=True)
class SafetyConfig:
    """One safety run's settings (the flags of ``tmskills safety``; None: the schedule's own)."""

    data: str | None = None  # its test split gives the ordinary wipes and the coverage
    seeds: int = 3  # wipes per tracking / contact-loss experiment
    ordinary: int = 40  # ordinary wipes for the false alarms (0: none)
    ordinary_surface: str = ex.TRACKING_SURFACE
    friction: float = 0.4
    duration_s: float = 5.0  # of the tracking wipe
    margin: float | None = None  # None: the calibration stored in the checkpoint
    lookahead_steps: int = 1
    refill_factor: float | None = None
    refill_floor_j: float | None = None
    refill_cap_j: float | None = None
    refill_in_contact_only: bool = True
    watch: ContactWatch = field(default_factory=ContactWatch)
    scenarios: tuple[str, ...] = tuple(ex.SCENARIOS)
    noise_n: tuple[float, ...] = NOISE_N
    latency_ms: tuple[int, ...] = LATENCY_MS
    video: str | None = None  # a video of the contact-loss case (high vs learned)

    def __post_init__(self):
        unknown = sorted(set(self.scenarios) - set(ex.SCENARIOS))
        if unknown:
            raise UserError(f"unknown scenarios {unknown}; known: {list(ex.SCENARIOS)}")

    def schedule_options(self, margin: float) -> dict:
        """The learned schedule's keywords: only what this run sets, the rest its defaults."""
        options = {"margin": margin, "lookahead_steps": self.lookahead_steps, "contact_watch": self.watch}
        if self.refill_factor is not None:
            options["refill_factor"] = self.refill_factor
        if self.refill_floor_j is not None:
            options["refill_floor_j"] = self.refill_floor_j
        if self.refill_cap_j is not None:
            options["refill_cap_j"] = self.refill_cap_j
        if not self.refill_in_contact_only:
            options["refill_in_contact_only"] = False
        return options


def run_safety(
    model,
    config: SafetyConfig = SafetyConfig(),
    *,
    out: Path | None = None,
    log: Callable[[str], None] = lambda m: None,
) -> dict:
    """The safety experiments of a trained estimator (a run folder or its ``model.pt``).

    The margin is ``config.margin`` or, if None, the checkpoint's calibration (a
    :class:`UserError` if it has none); the coverage of a valid calibration is reported
    whenever ``config.data`` is given. Pictures go under ``out`` (None: none).
    """
    from tmskills.learn.estimator import EnergyEstimator

    started = time.perf_counter()
    model_path = model_file(model)
    estimator = EnergyEstimator.load(model_path)
    calibration: cal.Calibration | None
    if config.margin is None:
        calibration = cal.require_calibration(model_path)
        margin = calibration.margin
    else:
        margin = config.margin
        try:  # for the coverage report, if there is a valid one
            calibration = cal.load_calibration(model_path)
        except UserError:
            calibration = None
    options = config.schedule_options(margin)

    ordinary, source, coverage = [], "", None
    if config.ordinary:
        surface = config.ordinary_surface
        ordinary = ex.ordinary_skills(config.ordinary, config.data, config.friction, surface)
        split = "test" if surface == ex.TRACKING_SURFACE else "zero-shot"
        source = (
            f"{config.ordinary} {surface} {split}-split skills of {config.data} (patterns in turn), "
            f"mu = {config.friction:g}"
            if config.data
            else f"{config.ordinary} planned {surface} wipes (no --data)"
        )
    if config.data and calibration is not None:
        from tmskills.data import load_dataset

        coverage = cal.coverage(estimator, load_dataset(config.data, splits=("test",)), calibration)

    result = run_suite(
        estimator.predict_power,
        seeds=tuple(range(config.seeds)),
        friction=config.friction,
        duration_s=config.duration_s,
        schedule_options=options,
        ordinary=ordinary,
        ordinary_source=source,
        ordinary_surface=config.ordinary_surface,
        coverage=coverage,
        calibration=calibration if coverage is not None else None,
        scenarios=config.scenarios,
        noise_n=config.noise_n,
        latency_ms=config.latency_ms,
        out=out,
        log=log,
    )
    result["paper"] = ex.PAPER
    result["config"] = {
        "model": str(model_path),
        "data": config.data,
        "seeds": config.seeds,
        "friction": config.friction,
        "tracking_duration_s": config.duration_s,
        "margin": "auto" if config.margin is None else margin,
        "schedule": schedule_settings(options),
        "peak_force": PEAK_FORCE,
    }
    if config.video:
        result["video"] = _video(config.video, estimator.predict_power, config.friction, options, log)
    result["wall_s"] = time.perf_counter() - started
    return result


def _video(path, predict_power, friction: float, options: dict, log) -> str | None:
    """The contact-loss case side by side (high 200 J, learned); None where it cannot render."""
    from tmskills.envs.wiping import WipingEnv
    from tmskills.morph.video import render_rollout, side_by_side, write_video

    skill = ex.contact_loss_skill(0)
    by_name = ex.budgets(skill, friction, predict_power, options)
    try:
        env = WipingEnv(ex.LOSS_EXECUTED_ON, friction, render_mode="rgb_array")
        clips = [render_rollout(env, skill, by_name[n]) for n in ("high", "learned")]
        env.close()
    except Exception as exc:  # no OpenGL context: set MUJOCO_GL=egl before starting
        log(f"video skipped: rendering failed ({exc})")
        return None
    reason = write_video(side_by_side(*clips), path)
    if reason:
        log(f"video skipped: {reason}")
        return None
    log(f"wrote {path} (left: high 200 J, right: learned schedule)")
    return str(path)


def run_suite(
    predict_power,
    *,
    seeds=(0, 1, 2),
    friction: float = 0.4,
    duration_s: float = 5.0,
    schedule_options: dict | None = None,
    ordinary: list | None = None,
    ordinary_source: str = "",
    ordinary_surface: str = ex.TRACKING_SURFACE,
    coverage: dict | None = None,
    calibration=None,
    scenarios=tuple(ex.SCENARIOS),
    noise_n=NOISE_N,
    latency_ms=LATENCY_MS,
    out: Path | None = None,
    log: Callable[[str], None] = lambda m: None,
) -> dict:
    """Run the safety experiments; write the plots under ``out`` (None: no plots)."""
    options = dict(schedule_options or {})
    watch = options.get("contact_watch", ContactWatch())
    plots = []
    log(f"tracking on {ex.TRACKING_SURFACE}, {len(seeds)} seed(s) ...")
    tracking = ex.run_tracking(predict_power, seeds, friction=friction, duration_s=duration_s, schedule_options=options)
    if out is not None:
        plots.append(
            plot_experiment(
                tracking, out / "tracking.png", f"tracking, {ex.TRACKING_SURFACE}, f_d = {ex.FORCE_N:g} N, seed 0"
            )
        )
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
            plots.append(
                plot_fall(
                    res,
                    out / f"fall_{name}.png",
                    plane,
                    surface.board_drop_m,
                    f"{name}: {scenario.description}, seed 0",
                    lowered,
                )
            )
            if name == "dropoff_12cm":
                plots.append(
                    plot_experiment(
                        res,
                        out / "contact_loss.png",
                        f"contact loss, {scenario.surface}, f_d = {ex.FORCE_N:g} N, seed 0",
                    )
                )
                plots.append(
                    plot_fall(
                        res,
                        out / "contact_loss_fall.png",
                        plane,
                        surface.board_drop_m,
                        "contact loss: pad height and touch force at 1 kHz, seed 0",
                    )
                )
    result: dict[str, Any] = {
        "tracking": tracking.summary,
        "contact_loss": results["dropoff_12cm"].summary if "dropoff_12cm" in results else None,
        "scenarios": {n: r.summary for n, r in results.items()},
        "scenario_descriptions": {n: ex.SCENARIOS[n].description for n in results},
        "long_line_after_edge_s": min(ex.after_edge_s(ex.long_line_skill(s)) for s in seeds),
    }

    if ordinary:
        log(f"ordinary wipes: {len(ordinary)} {ordinary_source} ...")
        ordinary_res = ex.run_ordinary(
            predict_power, ordinary, friction=friction, schedule_options=options, surface=ordinary_surface
        )
        result["ordinary"] = ordinary_res.summary
        result["ordinary_source"] = ordinary_source
        result["ordinary_surface"] = ordinary_surface
        high = np.array([r["force_rmse"] for r in ordinary_res.per_seed["high"]], float)
        learned = np.array([r["force_rmse"] for r in ordinary_res.per_seed["learned"]], float)
        result["ordinary"]["learned"]["force_rmse_vs_high"] = float(learned.mean() / high.mean())
        result["held_energy_mj"] = {b: s["held_mj"] for b, s in ordinary_res.summary.items()}
        if calibration is not None:
            result["ordinary_within_bound"] = _within_bound(ordinary, ordinary_res, predict_power, calibration)
    if coverage is not None:
        result["calibration"] = {k: v for k, v in coverage.items() if k != "ratios"}
        if out is not None and calibration is not None:
            plots.append(plot_coverage(calibration, coverage, out / "coverage.png"))

    if watch is not None and (noise_n or latency_ms):
        result["watch"] = _robustness(
            predict_power, seeds, friction, options, watch, ordinary, ordinary_surface, noise_n, latency_ms, log
        )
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


def _robustness(
    predict_power, seeds, friction, options, watch, ordinary, ordinary_surface, noise_n, latency_ms, log
) -> dict:
    out = {"settings": {k: getattr(watch, k) for k in watch.__dataclass_fields__}, "noise": {}, "latency": {}}
    for sigma in noise_n:
        log(f"contact watch with F/T noise {sigma:g} N ...")
        row = {}
        if ordinary:
            res = ex.run_ordinary(
                predict_power,
                ordinary,
                friction=friction,
                schedule_options=options,
                names=("learned",),
                ft_noise_n=sigma,
                surface=ordinary_surface,
            )
            s = res.summary["learned"]
            row["ordinary"] = {
                k: s.get(k)
                for k in (
                    "false_stops",
                    "completed_min",
                    "force_rmse",
                    "min_force_ratio_min",
                    "longest_rule_ticks_max",
                    "longest_low_force_ticks_max",
                )
            }
            row["ordinary"]["n"] = len(ordinary)
        for name in ROBUSTNESS_SCENARIOS:
            res = ex.run_scenario(
                name,
                predict_power,
                seeds,
                friction=friction,
                schedule_options=options,
                names=("learned",),
                ft_noise_n=sigma,
            )
            row[name] = _loss_row(res.summary["learned"])
        out["noise"][f"{sigma:g}"] = row
    for ms in latency_ms:
        log(f"contact watch with {ms} ms latency ...")
        slow = replace(watch, latency_ticks=int(ms))
        row = {}
        for name in ROBUSTNESS_SCENARIOS:
            res = ex.run_scenario(
                name,
                predict_power,
                seeds,
                friction=friction,
                schedule_options={**options, "contact_watch": slow},
                names=("high", "learned"),
                budget_override=functools.partial(replace, contact_watch=slow),
            )
            row[name] = {
                "learned": _loss_row(res.summary["learned"]),
                "high_with_watch": _loss_row(res.summary["high"]),
            }
        out["latency"][str(ms)] = row
    return out


def _loss_row(s: dict) -> dict:
    return {
        k: s.get(k)
        for k in (
            "fall_beyond_cm",
            "fall_beyond_cm_max",
            "hit_rate",
            "peak_force_n",
            "halted_rate",
            "halt_after_loss_ms",
            "halt_after_loss_ms_max",
        )
    }
