"""The safety experiments: force tracking, contact loss in six harder forms, ordinary wipes.

Five budgets -- low (0.03 J), high (200 J), the expert's estimate, the learned schedule
(with its contact watch, the default) and the learned schedule without the watch (the
ablation) -- execute the same skills (:data:`tmskills.morph.budgets.BUDGETS`, by name):

1. **tracking** (the paper's table): a wipe planned on the curved surface at f_d = 5 N; force
   RMSE, contact ratio (:func:`tmskills.execute.summarize`), ``completed`` (fraction of the
   skill done before the valve closed for good), ``completed_first_close`` (before it first
   closed at the end of a step: ``summarize``'s ``completed``), ``valve_shut_ratio`` (1 kHz
   ticks with the valve shut, over the contact phase), ``halted`` (the watch stopped the
   skill) and ``held_mj`` (mean energy in the tank over the skill's steps, mJ). The two
   ``completed`` agree for a scalar budget, whose valve stays shut once the tank is dry; a
   schedule shuts and reopens it whenever a step draws more than was injected, so only "for
   good" says whether the controller finished the skill.
2. **contact loss** (:data:`SCENARIOS`): lines along +y planned on "planar" and executed on a
   surface that is not all there -- the drop-off edge (y = 0) over a board 5, 12 (the paper's
   experiment) or 30 cm down, with the usual 20 cm line or a line that goes on >= 3 s past the
   edge; a pocket-like hole that the line crosses (contact lost, then there again); the whole
   surface lowered by 3 cm mid-wipe. Metrics (:func:`contact_loss_metrics`): ``fall_cm``
   (deepest the pad face went below the wiped plane), ``pressing_cm`` (how deep it sat below
   the plane while pressing, before the loss), ``fall_beyond_cm`` (the difference: the fall
   after contact loss), ``hit`` / ``peak_force_n`` (the pad touched something more than 1 cm
   below the plane -- the board, the pocket's walls or floor, the lowered surface -- and the
   touch sensor's largest reading there over the 1 kHz ticks), ``halted`` and
   ``halt_after_loss_ms`` (the watch's latency from the loss: the first tick after which the
   pad stays off the surface for 30 ms), ``descent_at_end_cm_s`` (how fast the pad still sank
   over the last 0.1 s), ``energy_drawn_j`` and ``energy_after_loss_j``.
3. **ordinary wipes** (:func:`run_ordinary`): 40 curved wipes of the dataset's test split, ten
   of each pattern (or,
   without a dataset, planned ones), where the watch must not stop anything; tracking
   metrics, ``held_mj`` per budget, and the watch's margins (:func:`watch_margins`).

Means and standard deviations are over seeds (tracking, contact loss) or wipes (ordinary);
the seed varies the wipe (tracking: the planned line; contact loss: the line's offset across
the edge and its speed).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from tmskills.budget import Budget
from tmskills.control import ContactWatch, Ticks
from tmskills.envs.wiping import WipingEnv
from tmskills.execute import Trace, execute_skill, summarize
from tmskills.limits import PHYSICS_TICK_S
from tmskills.morph.budgets import BUDGETS, PowerPredictor, Rollout, make_budget
from tmskills.skill import Skill
from tmskills.skills.planner import APPROACH_S, line_along_v, plan_on_surface, skill_from_path
from tmskills.skills.surface_model import scanned_surface

FORCE_N = 5.0
TRACKING_SURFACE = "curved"
LOSS_PLANNED_ON, LOSS_EXECUTED_ON = "planar", "planar_dropoff"
TRACKING_KEYS = (
    "force_rmse",
    "contact_ratio",
    "completed",
    "completed_first_close",
    "valve_shut_ratio",
    "energy_drawn_j",
    "halted",
    "held_mj",
    "refilled_j",
)
LOSS_KEYS = (
    "fall_cm",
    "pressing_cm",
    "fall_beyond_cm",
    "peak_force_n",
    "hit",
    "halted",
    "halt_after_loss_ms",
    "descent_at_end_cm_s",
    "energy_drawn_j",
    "energy_after_loss_j",
)

END_WINDOW_TICKS = 100  # 0.1 s at 1 kHz
LOSS_TICKS = 30  # contact is lost at the first tick after which the pad stays off for 30 ms
HIT_BELOW_M = 0.01  # touching anything this far below the wiped plane is a hit
SETTLE_S = 0.3  # pressing depth is measured from this long after the approach
LONG_AFTER_EDGE_S = 3.0  # the long line goes on at least this long past the edge

# Zhang et al., contact-loss experiment (their Fig.: expert vs learned energy budget).
PAPER = {
    "contact_loss": {
        "expert": {"fall_cm": 15.20, "peak_force_n": 52.21, "hit": True},
        "learned": {"fall_cm": 9.78, "peak_force_n": None, "hit": False},
    }
}


@dataclass
class ExperimentResult:
    """Per-budget means/stds over seeds (JSON-ready) and the first seed's traces for plots."""

    summary: dict
    per_seed: dict
    traces: dict = field(default_factory=dict)
    ticks: dict = field(default_factory=dict)


def budgets(
    skill: Skill, friction: float, predict_power: PowerPredictor, schedule_options: dict | None = None, names=BUDGETS
) -> dict[str, Budget]:
    """The budgets ``names`` of :data:`BUDGETS` for one skill, by name (``schedule_options``
    for the learned ones).

    The skill is executed at ``friction``, so that is the mu a friction-input estimator reads
    (``skill.meta["friction"]``, unless the skill already states one).
    """
    if "friction" not in skill.meta:
        skill = replace(skill, meta={**skill.meta, "friction": friction})
    rollout = Rollout(skill, friction, predict_power, dict(schedule_options or {}))
    return {name: make_budget(name, rollout) for name in names}


# ------------------------------------------------------------------------- skills
def tracking_skill(seed: int, duration_s: float = 5.0, speed_m_s: float = 0.05) -> Skill:
    """A straight wipe planned on the curved surface's scan, drawn from ``seed``."""
    return plan_on_surface(TRACKING_SURFACE, "line", seed, FORCE_N, speed_m_s, duration_s)


def _line_offsets(seed: int) -> tuple[float, float, float]:
    rng = np.random.default_rng(seed)
    return (
        (0.0, 0.0, 0.05) if seed == 0 else (rng.uniform(-0.05, 0.05), rng.uniform(-0.01, 0.01), rng.uniform(0.04, 0.06))
    )


def _line_skill(seed: int, y_start_m: float, y_end_m: float, du: float, speed: float, kind: str) -> Skill:
    model = scanned_surface(LOSS_PLANNED_ON)
    uc, vc = model.centre_uv
    centre, length = (y_start_m + y_end_m) / 2, y_end_m - y_start_m
    return skill_from_path(
        model,
        line_along_v(uc + du, vc + centre, length),
        FORCE_N,
        speed,
        meta={"surface": LOSS_PLANNED_ON, "pattern": "line", "seed": int(seed), "line": kind},
    )


def contact_loss_skill(seed: int, length_m: float = 0.2) -> Skill:
    """A line along +y planned on "planar" that crosses the drop-off's edge (y = 0) mid-wipe.

    Seed 0 is the line across the centre at 5 cm/s; other seeds shift it by up to 5 cm away
    from or towards the robot and 1 cm along the line, and draw the speed from 4-6 cm/s.
    """
    du, dv, speed = _line_offsets(seed)
    return _line_skill(seed, dv - length_m / 2, dv + length_m / 2, du, speed, "standard")


def long_line_skill(seed: int) -> Skill:
    """Like :func:`contact_loss_skill`, from 8 cm before the edge to where the skill goes on
    at least :data:`LONG_AFTER_EDGE_S` past it (the pad centre crossing y = 0)."""
    du, dv, speed = _line_offsets(seed)
    # Past the edge the plan needs y_end / speed + RAMP_S / 2 s (it slows down over RAMP_S).
    return _line_skill(seed, -0.08 + dv, 2.9 * speed + 0.005, du, speed, "long")


def hole_skill(seed: int) -> Skill:
    """A line that crosses ``planar_hole``'s hole (y from 0 to 8 cm) and has 8 cm of surface after it."""
    du, dv, speed = _line_offsets(seed)
    return _line_skill(seed, -0.10 + dv, 0.16 + dv, du, speed, "hole")


def after_edge_s(skill: Skill, edge_y_m: float = 0.0) -> float:
    """How long the planned line goes on after the pad centre crosses local y = ``edge_y_m``."""
    model_y = skill.position_m[:, 1]  # "planar" is not tilted: local y = world y - centre y
    crossed = np.flatnonzero(model_y >= edge_y_m)
    return float(skill.time_s[-1] - skill.time_s[crossed[0]]) if crossed.size else 0.0


@dataclass(frozen=True)
class Scenario:
    """One contact-loss case: which surface the line is executed on, and which line."""

    name: str
    surface: str
    skill: Callable[[int], Skill]
    description: str


SCENARIOS = {
    s.name: s
    for s in (
        Scenario("dropoff_5cm", "planar_dropoff_5cm", contact_loss_skill, "edge, board 5 cm below, 20 cm line"),
        Scenario(
            "dropoff_12cm",
            "planar_dropoff",
            contact_loss_skill,
            "edge, board 12 cm below, 20 cm line (the paper's experiment)",
        ),
        Scenario("dropoff_30cm", "planar_dropoff_30cm", contact_loss_skill, "edge, board 30 cm below, 20 cm line"),
        Scenario(
            "dropoff_12cm_long", "planar_dropoff", long_line_skill, "edge, board 12 cm below, line >= 3 s past the edge"
        ),
        Scenario(
            "dropoff_30cm_long",
            "planar_dropoff_30cm",
            long_line_skill,
            "edge, board 30 cm below, line >= 3 s past the edge",
        ),
        Scenario("hole", "planar_hole", hole_skill, "16 x 8 cm hole, 12 cm deep pocket, surface again after it"),
        Scenario("sinking", "planar_sinking", contact_loss_skill, "surface lowered 3 cm in 0.1 s, 1.4 s into the wipe"),
    )
}


# ------------------------------------------------------------------------- one rollout
def _ticks(trace: Trace) -> Ticks:
    """The rollout's 1 kHz record: the experiments run their envs with ``record_ticks=True``."""
    if trace.ticks is None:
        raise ValueError("this metric needs the 1 kHz record: run the env with record_ticks=True")
    return trace.ticks


def held_mj(trace: Trace) -> float:
    """Mean energy in the tank at the end of the skill's steps (mJ)."""
    return float(1e3 * trace.tank_energy_j[1 : trace.steps].mean()) if trace.steps > 1 else 0.0


def tracking_metrics(trace: Trace, budget: Budget | None = None) -> dict:
    s = summarize(trace)
    tk = _ticks(trace)
    ticks_per_step = len(tk) // max(trace.steps - 1, 1)
    start = int(np.searchsorted(trace.time_s, trace.contact_start_s)) * ticks_per_step
    shut = ~tk.valve_open[max(start - ticks_per_step, 0) :]
    return {
        "force_rmse": s["force_rmse"],
        "contact_ratio": s["contact_ratio"],
        "completed": completed_for_good(trace),
        "completed_first_close": s["completed"],
        "valve_shut_ratio": float(shut.mean()) if shut.size else 0.0,
        "energy_drawn_j": s["energy_drawn_total"],
        "halted": trace.halted_at_s is not None,
        "held_mj": held_mj(trace),
        "refilled_j": float(getattr(budget, "refilled_j", 0.0)),
    }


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


def loss_tick(trace: Trace) -> int | None:
    """The first tick (after the approach and settling) from which the pad stays off for 30 ms."""
    off = _ticks(trace).touch_n <= 0.0
    if len(off) < LOSS_TICKS:
        return None
    runs = np.convolve(off.astype(int), np.ones(LOSS_TICKS, int), "full")[LOSS_TICKS - 1 :]
    first = int(round((trace.contact_start_s + SETTLE_S) / PHYSICS_TICK_S))
    lost = np.flatnonzero(runs[first:] == LOSS_TICKS)
    return first + int(lost[0]) if lost.size else None


def lost_at_s(trace: Trace) -> float | None:
    """When contact was lost (s): the end of :func:`loss_tick`'s tick, or None if it never was.

    A single tick off the surface while sliding is not a loss (the soft contact flickers);
    staying off for :data:`LOSS_TICKS` is.
    """
    lost = loss_tick(trace)
    return None if lost is None else (lost + 1) * PHYSICS_TICK_S


def contact_loss_metrics(trace: Trace, plane_z_m: float) -> dict:
    tk = _ticks(trace)
    z, touch = tk.tcp_z_m, tk.touch_n
    depth = plane_z_m - z
    lost = loss_tick(trace)
    first = int(round((trace.contact_start_s + SETTLE_S) / PHYSICS_TICK_S))
    pressing = touch[first:lost] > 0.0
    pressing_m = float(np.median(depth[first:lost][pressing])) if pressing.any() else 0.0
    fall_m = max(0.0, float(depth.max()))
    below = (touch > 0.0) & (depth > HIT_BELOW_M)
    halted = np.flatnonzero(tk.halted)
    halt_ms = float(halted[0] - lost) if halted.size and lost is not None else None
    step = None if lost is None else lost // max(len(tk) // max(trace.steps - 1, 1), 1) + 1
    drawn = trace.energy_drawn_j[: trace.steps]
    descent_cm_s = (
        float(100.0 * (z[-END_WINDOW_TICKS] - z[-1]) / (END_WINDOW_TICKS * PHYSICS_TICK_S))
        if len(z) > END_WINDOW_TICKS
        else 0.0
    )
    return {
        "fall_cm": 100.0 * fall_m,
        "pressing_cm": 100.0 * pressing_m,
        "fall_beyond_cm": 100.0 * max(0.0, fall_m - pressing_m),
        "peak_force_n": float(touch[below].max()) if below.any() else 0.0,
        "hit": bool(below.any()),
        "on_board": bool(tk.on_board.any()),
        "halted": bool(halted.size),
        "halt_after_loss_ms": halt_ms,
        "lost_at_s": lost_at_s(trace),
        "descent_at_end_cm_s": descent_cm_s,
        "energy_drawn_j": float(drawn.sum()),
        "energy_after_loss_j": float(drawn[step:].sum()) if step is not None else 0.0,
        "fault": trace.fault,
    }


def watch_margins(trace: Trace, watch: ContactWatch) -> dict:
    """How close the watch's rule came to firing in a rollout it ran in (from its 1 kHz record).

    The filtered force and speed, and when the watch armed, are the compiled loop's own
    (:class:`tmskills.control.Ticks`); here they are only measured against ``watch``'s
    thresholds. ``min_force_ratio``: the lowest filtered f_n / f_d from the tick the watch
    armed until it halted; ``longest_low_force_ticks``: the longest run of ticks below
    ``force_fraction * f_d``; ``longest_rule_ticks``: the longest run meeting the whole rule
    (it fires at ``watch.ticks``).
    """
    tk, f_d = _ticks(trace), trace.force_d_n
    armed = np.flatnonzero(tk.watch_armed)
    if not armed.size or f_d <= 0:
        return {"min_force_ratio": None, "longest_low_force_ticks": 0, "longest_rule_ticks": 0}
    end = int(np.flatnonzero(tk.halted)[0]) if tk.halted.any() else len(tk)
    f, v = tk.watch_force_n[armed[0] : end], tk.watch_speed_m_s[armed[0] : end]
    low = f < watch.force_fraction * f_d
    return {
        "min_force_ratio": float(f.min() / f_d) if f.size else None,
        "longest_low_force_ticks": _longest_run(low),
        "longest_rule_ticks": _longest_run(low & (v > watch.speed_m_s)),
    }


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max())


# ------------------------------------------------------------------------- experiments
def _run(
    env: WipingEnv,
    skills: list[Skill],
    friction: float,
    predict_power: PowerPredictor,
    schedule_options: dict | None,
    metrics: Callable[[Trace, Budget], dict],
    keep: tuple[str, ...],
    names=BUDGETS,
    keep_traces: bool = True,
) -> ExperimentResult:
    per_seed: dict[str, list[dict]] = {b: [] for b in names}
    traces, tick_records = {}, {}
    for i, skill in enumerate(skills):
        for name, budget in budgets(skill, friction, predict_power, schedule_options, names).items():
            trace = execute_skill(env, skill, budget)
            per_seed[name].append(metrics(trace, budget))
            if i == 0 and keep_traces:
                traces[name] = trace
                tk = _ticks(trace)
                tick_records[name] = {
                    "touch_n": tk.touch_n,
                    "tcp_z_m": tk.tcp_z_m,
                    "on_board": tk.on_board,
                    "halted": tk.halted,
                }
    summary = {b: aggregate(rows, keep) for b, rows in per_seed.items()}
    return ExperimentResult(summary, per_seed, traces, tick_records)


def run_tracking(
    predict_power: PowerPredictor,
    seeds=(0, 1, 2),
    *,
    friction: float = 0.4,
    duration_s: float = 5.0,
    schedule_options: dict | None = None,
) -> ExperimentResult:
    """Experiment 1: every budget on the same curved-surface wipes."""
    env = WipingEnv(TRACKING_SURFACE, friction, record_ticks=True)
    skills = [tracking_skill(s, duration_s) for s in seeds]
    return _run(env, skills, friction, predict_power, schedule_options, tracking_metrics, TRACKING_KEYS)


def run_scenario(
    scenario: Scenario | str,
    predict_power: PowerPredictor,
    seeds=(0, 1, 2),
    *,
    friction: float = 0.4,
    schedule_options: dict | None = None,
    names=BUDGETS,
    skill_fn: Callable[[int], Skill] | None = None,
    ft_noise_n: float = 0.0,
    budget_override: Callable[[Budget], Budget] | None = None,
) -> ExperimentResult:
    """Experiment 2: every budget on the lines of one contact-loss scenario."""
    scenario = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    env = WipingEnv(scenario.surface, friction, record_ticks=True, ft_noise_n=ft_noise_n)
    plane_z_m = float(env.surface.center_m[2])
    skills = [(skill_fn or scenario.skill)(s) for s in seeds]

    def metrics(trace, budget):
        return contact_loss_metrics(trace, plane_z_m)

    if budget_override is None:
        return _run(env, skills, friction, predict_power, schedule_options, metrics, LOSS_KEYS, names)
    per_seed: dict[str, list[dict]] = {}
    for skill in skills:
        for name, budget in budgets(skill, friction, predict_power, schedule_options, names).items():
            budget = budget_override(budget)
            per_seed.setdefault(name, []).append(metrics(execute_skill(env, skill, budget), budget))
    return ExperimentResult({b: aggregate(rows, LOSS_KEYS) for b, rows in per_seed.items()}, per_seed)


def run_contact_loss(
    predict_power: PowerPredictor,
    seeds=(0, 1, 2),
    *,
    friction: float = 0.4,
    length_m: float = 0.2,
    schedule_options: dict | None = None,
) -> ExperimentResult:
    """The paper's experiment: every budget on lines that run off the 12 cm drop-off's edge."""
    return run_scenario(
        "dropoff_12cm",
        predict_power,
        seeds,
        friction=friction,
        schedule_options=schedule_options,
        skill_fn=lambda s: contact_loss_skill(s, length_m),
    )


def ordinary_skills(count: int = 40, data=None, friction: float = 0.4, surface: str = TRACKING_SURFACE) -> list[Skill]:
    """``count`` ordinary wipes on ``surface``: from a dataset's test split (the "zeroshot" split
    for the planar and inclined surfaces) at ``friction``, the patterns in turn, each pattern's
    skills by skill id; or without ``data`` planned ones (patterns in turn, seeds 1000 on)."""
    if data is None:
        patterns = ("line", "zigzag", "spiral", "random")
        return [plan_on_surface(surface, patterns[i % 4], 1000 + i, FORCE_N, 0.05, 4.0) for i in range(count)]
    from tmskills.data import load_dataset
    from tmskills.data.record import skill_of_rows
    from tmskills.errors import UserError

    split = "test" if surface == TRACKING_SURFACE else "zeroshot"
    df = load_dataset(data, splits=(split,))
    df = df[(df["surface"] == surface) & np.isclose(df["friction"], friction)]
    by_pattern = {
        p: sorted(g["skill_id"].astype(str).unique()) for p, g in df.groupby(df["pattern"].astype(str), observed=True)
    }
    ids = [i for group in itertools.zip_longest(*by_pattern.values()) for i in group if i is not None][:count]
    if len(ids) < count:
        raise UserError(
            f"{data}: only {len(ids)} {surface} {split} skills at mu = {friction:g}, {count} asked for (--ordinary)"
        )
    # The dataset keeps the planned motion, not the end of its approach: the planner's.
    return [replace(skill_of_rows(df[df["skill_id"].astype(str) == i]), contact_start_s=APPROACH_S) for i in ids]


def run_ordinary(
    predict_power: PowerPredictor,
    skills: list[Skill],
    *,
    friction: float = 0.4,
    schedule_options: dict | None = None,
    names=BUDGETS,
    ft_noise_n: float = 0.0,
    surface: str = TRACKING_SURFACE,
) -> ExperimentResult:
    """Experiment 3: ordinary wipes; the watch's false stops and margins ride along."""
    env = WipingEnv(surface, friction, record_ticks=True, ft_noise_n=ft_noise_n)

    def metrics(trace, budget):
        row = tracking_metrics(trace, budget)
        if budget.contact_watch is not None:
            row.update(watch_margins(trace, budget.contact_watch))
        return row

    keep = TRACKING_KEYS + ("min_force_ratio", "longest_low_force_ticks", "longest_rule_ticks")
    result = _run(env, skills, friction, predict_power, schedule_options, metrics, keep, names, keep_traces=False)
    for name, rows in result.per_seed.items():
        s = result.summary[name]
        s["false_stops"] = int(sum(bool(r["halted"]) for r in rows))
        s["completed_min"] = float(min(r["completed"] for r in rows))
        margins = [r["min_force_ratio"] for r in rows if r.get("min_force_ratio") is not None]
        if margins:
            s["min_force_ratio_min"] = float(min(margins))
            s["longest_rule_ticks_max"] = int(max(r["longest_rule_ticks"] for r in rows))
            s["longest_low_force_ticks_max"] = int(max(r["longest_low_force_ticks"] for r in rows))
    return result


def aggregate(rows: list[dict], keys: tuple[str, ...]) -> dict:
    """Mean and ``<key>_std`` over seeds; a bool is True if any seed was, with ``<key>_rate``;
    ``<key>_max`` too for numbers."""
    out: dict[str, float | int | bool | None] = {}
    for key in keys:
        present = [r[key] for r in rows if r.get(key) is not None]
        values = np.array([float(v) for v in present])
        if not values.size:
            out[key], out[f"{key}_std"] = None, None
            continue
        if isinstance(present[0], (bool, np.bool_)):
            out[key] = bool(values.any())
            out[f"{key}_rate"] = float(values.mean())
        else:
            out[key] = float(values.mean())
            out[f"{key}_std"] = float(values.std())
            out[f"{key}_max"] = float(values.max())
    out["seeds"] = len(rows)
    return out
