"""The paper's safety experiments: force tracking in contact, and a fall after contact loss.

Each budget -- low (0.03 J), high (200 J), the expert's estimate, and the learned schedule --
executes the same skills:

1. **tracking**: a wipe planned on the curved surface at f_d = 5 N; force RMSE, contact ratio
   (:func:`tmskills.execute.summarize`), ``completed`` (fraction of the skill done before the
   valve closed for good), ``completed_first_close`` (before it first closed at the end of a
   step: ``summarize``'s ``completed``) and ``valve_shut_ratio`` (1 kHz ticks with the valve
   shut, over the contact phase). The two ``completed`` agree for a scalar budget, whose valve
   stays shut once the tank is dry; a schedule shuts and reopens it whenever a step draws more
   than was injected, so only "for good" says whether the controller finished the skill.
2. **contact loss**: a line from the robot's right to its left planned on "planar" and executed
   on "planar_dropoff", whose patch ends at y = 0 above a rigid board 12 cm down. ``fall_cm``:
   how far the pad face went below the surface plane at most; ``peak_force_n``: the pad's touch
   sensor (summed contact normal force) at its largest over the 1 kHz ticks in contact with the
   board; ``hit``: the pad touched the board; ``descent_at_end_cm_s``: how fast the pad was still
   sinking over the skill's last 0.1 s (a fall that has not reached the board by the end of the
   skill is slowed, not stopped). ``fall_cm`` includes the ~0.3 cm the sprung pad sits below the
   plane while pressing with 5 N.

Means and standard deviations are over seeds; the seed varies the wipe (tracking: the planned
line; contact loss: the line's offset across the edge and its speed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from tmskills.envs.wiping import WipingEnv
from tmskills.execute import Trace, execute_skill, summarize
from tmskills.expert import expert_energy_j
from tmskills.morph.schedule import Budget, EnergySchedule, scalar_budget, scheduled_budget
from tmskills.skill import Skill
from tmskills.skills.planner import line_along_v, plan_on_surface, skill_from_path
from tmskills.skills.surface_model import scanned_surface

PowerPredictor = Callable[[Skill], np.ndarray]  # skill -> predicted W per control step

BUDGETS = ("low", "high", "expert", "learned")
LOW_J, HIGH_J = 0.03, 200.0
FORCE_N = 5.0
TRACKING_SURFACE = "curved"
LOSS_PLANNED_ON, LOSS_EXECUTED_ON = "planar", "planar_dropoff"
TRACKING_KEYS = ("force_rmse", "contact_ratio", "completed", "completed_first_close",
                 "valve_shut_ratio", "energy_drawn_j")
LOSS_KEYS = ("fall_cm", "peak_force_n", "hit", "descent_at_end_cm_s", "energy_drawn_j")

END_WINDOW_TICKS = 100  # 0.1 s at 1 kHz

# Zhang et al., contact-loss experiment (their Fig.: expert vs learned energy budget).
PAPER = {"contact_loss": {"expert": {"fall_cm": 15.20, "peak_force_n": 52.21, "hit": True},
                          "learned": {"fall_cm": 9.78, "peak_force_n": None, "hit": False}}}


@dataclass
class ExperimentResult:
    """Per-budget means/stds over seeds (JSON-ready) and the first seed's traces for plots."""

    summary: dict
    per_seed: dict
    traces: dict = field(default_factory=dict)
    ticks: dict = field(default_factory=dict)


def budgets(skill: Skill, friction: float, predict_power: PowerPredictor,
            schedule_options: dict | None = None) -> list[Budget]:
    """The four budgets of the paper for one skill."""
    schedule = EnergySchedule.from_power(predict_power(skill), skill.dt_s, **(schedule_options or {}))
    return [scalar_budget("low", LOW_J), scalar_budget("high", HIGH_J),
            scalar_budget("expert", expert_energy_j(skill, friction)),
            scheduled_budget("learned", schedule)]


def tracking_skill(seed: int, duration_s: float = 5.0, speed_m_s: float = 0.05) -> Skill:
    """A straight wipe planned on the curved surface's scan, drawn from ``seed``."""
    return plan_on_surface(TRACKING_SURFACE, "line", seed, FORCE_N, speed_m_s, duration_s)


def contact_loss_skill(seed: int, length_m: float = 0.2) -> Skill:
    """A line along +y planned on "planar" that crosses the drop-off's edge (y = 0) mid-wipe.

    Seed 0 is the line across the centre at 5 cm/s; other seeds shift it by up to 5 cm away
    from or towards the robot and 1 cm along the line, and draw the speed from 4-6 cm/s.
    """
    model = scanned_surface(LOSS_PLANNED_ON)
    uc, vc = model.centre_uv
    rng = np.random.default_rng(seed)
    du, dv, speed = (0.0, 0.0, 0.05) if seed == 0 else (
        rng.uniform(-0.05, 0.05), rng.uniform(-0.01, 0.01), rng.uniform(0.04, 0.06))
    return skill_from_path(model, line_along_v(uc + du, vc + dv, length_m), FORCE_N, speed,
                           meta={"surface": LOSS_PLANNED_ON, "pattern": "line", "seed": int(seed)})


def execute_budget(env: WipingEnv, skill: Skill, budget: Budget) -> Trace:
    return execute_skill(env, skill, tank_energy_j=budget.tank_initial_j, injection=budget.injection)


def tracking_metrics(trace: Trace) -> dict:
    s = summarize(trace)
    ticks_per_step = len(trace.ticks) // max(trace.steps - 1, 1)
    start = int(np.searchsorted(trace.time_s, trace.contact_start_s)) * ticks_per_step
    shut = ~trace.ticks.valve_open[max(start - ticks_per_step, 0):]
    return {"force_rmse": s["force_rmse"], "contact_ratio": s["contact_ratio"],
            "completed": completed_for_good(trace), "completed_first_close": s["completed"],
            "valve_shut_ratio": float(shut.mean()) if shut.size else 0.0,
            "energy_drawn_j": s["energy_drawn_total"]}


def completed_for_good(trace: Trace) -> float:
    """Fraction of the skill's time before the valve shut and never opened again.

    1.0 if it is open at the end; a rollout that ended early (unstable) counts to its end.
    """
    n = trace.steps
    valve = trace.valve[:n]
    open_steps = np.flatnonzero(valve)
    closed_from = min(open_steps[-1] + 1, n - 1) if open_steps.size else 0
    if valve[-1] and n == len(trace.time_s):
        return 1.0
    return float(trace.time_s[closed_from] / trace.time_s[-1])


def contact_loss_metrics(trace: Trace, plane_z_m: float) -> dict:
    z, on_board, touch = trace.ticks.tcp_z_m, trace.ticks.on_board, trace.ticks.touch_n
    return {"fall_cm": float(100.0 * max(0.0, plane_z_m - z.min())),
            "peak_force_n": float(touch[on_board].max()) if on_board.any() else 0.0,
            "hit": bool(on_board.any()),
            "descent_at_end_cm_s": float(100.0 * (z[-END_WINDOW_TICKS] - z[-1]) / (END_WINDOW_TICKS * 1e-3))
            if len(z) > END_WINDOW_TICKS else 0.0,
            "energy_drawn_j": float(trace.energy_drawn_j[:trace.steps].sum())}


def _run(env: WipingEnv, skills: list[Skill], friction: float, predict_power: PowerPredictor,
         schedule_options: dict | None, metrics: Callable[[Trace], dict],
         keep: tuple[str, ...]) -> ExperimentResult:
    per_seed = {b: [] for b in BUDGETS}
    traces, tick_records = {}, {}
    for i, skill in enumerate(skills):
        for budget in budgets(skill, friction, predict_power, schedule_options):
            trace = execute_budget(env, skill, budget)
            per_seed[budget.name].append(metrics(trace))
            if i == 0:
                traces[budget.name] = trace
                tick_records[budget.name] = {"touch_n": trace.ticks.touch_n,
                                             "tcp_z_m": trace.ticks.tcp_z_m,
                                             "on_board": trace.ticks.on_board}
    summary = {b: aggregate(rows, keep) for b, rows in per_seed.items()}
    return ExperimentResult(summary, per_seed, traces, tick_records)


def run_tracking(predict_power: PowerPredictor, seeds=(0, 1, 2), *, friction: float = 0.4,
                 duration_s: float = 5.0, schedule_options: dict | None = None) -> ExperimentResult:
    """Experiment 1: every budget on the same curved-surface wipes."""
    env = WipingEnv(TRACKING_SURFACE, friction, record_ticks=True)
    skills = [tracking_skill(s, duration_s) for s in seeds]
    return _run(env, skills, friction, predict_power, schedule_options, tracking_metrics, TRACKING_KEYS)


def run_contact_loss(predict_power: PowerPredictor, seeds=(0, 1, 2), *, friction: float = 0.4,
                     length_m: float = 0.2, schedule_options: dict | None = None) -> ExperimentResult:
    """Experiment 2: every budget on lines that run off the drop-off's edge."""
    env = WipingEnv(LOSS_EXECUTED_ON, friction, record_ticks=True)
    plane_z_m = float(env.surface.center_m[2])
    skills = [contact_loss_skill(s, length_m) for s in seeds]
    return _run(env, skills, friction, predict_power, schedule_options,
                lambda trace: contact_loss_metrics(trace, plane_z_m), LOSS_KEYS)


def aggregate(rows: list[dict], keys: tuple[str, ...]) -> dict:
    """Mean and ``<key>_std`` over seeds; a bool is True if any seed was, with ``<key>_rate``."""
    out = {}
    for key in keys:
        values = np.array([float(r[key]) for r in rows if r[key] is not None])
        if not values.size:
            out[key], out[f"{key}_std"] = None, None
            continue
        out[key] = bool(values.any()) if isinstance(rows[0][key], bool) else float(values.mean())
        if isinstance(rows[0][key], bool):
            out[f"{key}_rate"] = float(values.mean())
        else:
            out[f"{key}_std"] = float(values.std())
    out["seeds"] = len(rows)
    return out
