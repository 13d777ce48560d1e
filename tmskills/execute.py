"""Execute a skill through the wiping environment and record what happened, step by step.

The trace has one row per skill sample, laid out as :mod:`tmskills.schema` defines: row
``i`` holds the desired motion at ``t_i`` and what the robot did during the control period
that ends at ``t_i`` (row 0 is the start).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import cast

import numpy as np

from tmskills import schema
from tmskills.budget import Budget, ScalarBudget
from tmskills.control import ContactWatch, Ticks
from tmskills.envs.wiping import ACTION_INJECT, OBS_SLICES, WipingEnv
from tmskills.errors import UserError
from tmskills.skill import Skill


@dataclass
class Trace:
    """Recorded rollout. Arrays have one row per skill sample; SI units; world frame."""

    time_s: np.ndarray
    desired_pos: np.ndarray  # (N, 3) x_d
    desired_twist: np.ndarray  # (N, 6) xdot_d
    force_d_n: float  # f_d
    pos: np.ndarray  # (N, 3) measured pad-face position
    quat: np.ndarray  # (N, 4)
    twist: np.ndarray  # (N, 6) measured
    wrench: np.ndarray  # (N, 6) load-compensated F/T, tool frame
    f_cntr: np.ndarray  # (N, 6) controller wrench sigma*f_cntr at the step's last 1 kHz tick
    # The tank's account of each step, named as in tmskills.schema.TANK:
    power_w: np.ndarray  # the label: mean power the tank paid in the step ending here
    energy_drawn_j: np.ndarray
    energy_injected_j: np.ndarray
    tank_energy_j: np.ndarray  # after the step
    normal_force_n: np.ndarray
    contact: np.ndarray  # bool
    valve: np.ndarray  # bool, open after the step
    tank_initial_j: float
    contact_start_s: float
    unstable: bool  # the episode terminated on a fault (the state is not trustworthy)
    steps: int  # rows actually executed (< N if the episode ended early)
    wall_s: float
    ticks: Ticks | None = None  # every 1 kHz tick of the rollout, if the env records ticks
    fault: str | None = None  # why it terminated (WipingEnv's info["fault"]), if it did
    halted_at_s: float | None = None  # when the controller halted (WipingEnv's "Halt"), if it did
    energy_refused_j: float = 0.0  # what the tank's ceiling did not store (J)
    tank_max_j: float | None = None  # the tank's ceiling in this rollout (J)


def execute_skill(
    env: WipingEnv,
    skill: Skill,
    budget: Budget | None = None,
    *,
    tank_energy_j: float | None = None,
    seed: int | None = 0,
    contact_watch: ContactWatch | None | str = "budget",
    injection: Budget | None = None,
) -> Trace:
    """Run ``skill`` on ``env`` from its start, paid by ``budget`` (:class:`tmskills.budget.Budget`).

    The budget is reset, the tank starts with its ``tank_initial_j`` (or ``tank_energy_j``) and
    before step k it injects ``budget.inject_j(k, info)``; without a budget the tank starts with
    ``tank_energy_j`` (200 J) and nothing is injected. ``injection`` is another name for
    ``budget``. Stops where the episode ends: at the skill's end, at the env's
    ``max_episode_s``, or on a fault (``Trace.steps`` then counts the rows that ran).
    ``contact_watch`` runs in the 1 kHz loop (``WipingEnv``'s reset option); by default the
    budget's own.
    """
    if injection is not None:
        if budget is not None:
            raise ValueError("give a budget or an injection, not both (they are the same argument)")
        budget = injection
    if budget is None:
        budget = ScalarBudget(200.0 if tank_energy_j is None else tank_energy_j)
    elif not isinstance(budget, Budget):
        raise TypeError(
            f"budget must follow tmskills.budget.Budget (tank_initial_j, contact_watch, "
            f"reset(), inject_j(k, info)), got {type(budget).__name__}"
        )
    if isinstance(contact_watch, str):
        if contact_watch != "budget":
            raise ValueError(f"contact_watch must be a ContactWatch, None or 'budget', got {contact_watch!r}")
        contact_watch = budget.contact_watch
    tank_energy_j = budget.tank_initial_j if tank_energy_j is None else tank_energy_j
    env = cast(WipingEnv, env.unwrapped) if hasattr(env, "unwrapped") else env
    if abs(skill.dt_s - env.control_period_s) > 1e-9:
        raise UserError(
            f"skill is sampled every {skill.dt_s} s but the environment steps every {env.control_period_s} s"
        )
    n = len(skill)
    rec = {name: np.zeros(n) for name in schema.TANK}
    pos, quat, twist, wrench = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 6)), np.zeros((n, 6))
    f_cntr = np.zeros((n, 6))
    action = np.zeros(env.action_space.shape)
    ticks: list[Ticks] = []
    wall = time.perf_counter()
    budget.reset()
    options = {"skill": skill, "tank_energy_j": tank_energy_j}
    if contact_watch is not None:
        options["contact_watch"] = contact_watch
    obs, info = env.reset(seed=seed, options=options)
    _store(rec, pos, quat, twist, wrench, 0, obs, info)
    steps, fault = 1, None
    for k in range(1, n):
        action[ACTION_INJECT] = float(budget.inject_j(k, info))
        obs, _, terminated, truncated, info = env.step(action)
        _store(rec, pos, quat, twist, wrench, k, obs, info)
        f_cntr[k] = env.controller.last_wrench
        if env.record_ticks:
            tick = env.last_ticks
            assert tick is not None  # the step just recorded them
            ticks.append(tick)
        steps = k + 1
        if terminated or truncated:
            fault = info.get("fault") if terminated else None
            break
    return Trace(
        time_s=skill.time_s.copy(),
        desired_pos=skill.position_m.copy(),
        desired_twist=skill.twist.copy(),
        force_d_n=skill.force_n,
        pos=pos,
        quat=quat,
        twist=twist,
        wrench=wrench,
        f_cntr=f_cntr,
        tank_initial_j=float(tank_energy_j),
        contact_start_s=skill.contact_start_s,
        unstable=fault is not None,
        fault=fault,
        steps=steps,
        wall_s=time.perf_counter() - wall,
        ticks=Ticks.concatenate(ticks) if env.record_ticks else None,
        halted_at_s=info.get("halted_at_s"),
        energy_refused_j=env.controller.energy_refused_j,
        tank_max_j=env.controller.tank_max_j,
        **{k: (v.astype(bool) if k in schema.BOOLEAN else v) for k, v in rec.items()},
    )


def _store(rec, pos, quat, twist, wrench, k, obs, info) -> None:
    pos[k] = obs[OBS_SLICES["tcp_pos"]]
    quat[k] = obs[OBS_SLICES["tcp_quat"]]
    twist[k] = obs[OBS_SLICES["tcp_twist"]]
    wrench[k] = obs[OBS_SLICES["wrench"]]
    for column, key in schema.STEP_INFO.items():
        rec[column][k] = info[key]


def summarize(trace: Trace) -> dict:
    """The rollout's headline numbers (JSON-ready). Force figures cover the contact phase;
    ``completed`` is the share of the skill's time done (before the valve closed, or the episode
    ended: at its time limit or on a fault)."""
    n = trace.steps
    t = trace.time_s[:n]
    phase = t >= trace.contact_start_s
    in_contact = trace.contact[:n] & phase
    f = trace.normal_force_n[:n]
    drawn = float(trace.energy_drawn_j[:n].sum())
    injected = float(trace.energy_injected_j[:n].sum())
    final = float(trace.tank_energy_j[n - 1])
    closed = np.flatnonzero(~trace.valve[:n])
    return {
        "mean_normal_force": float(f[in_contact].mean()) if in_contact.any() else 0.0,
        "force_rmse": float(np.sqrt(np.mean((f[in_contact] - trace.force_d_n) ** 2))) if in_contact.any() else None,
        "contact_ratio": float(in_contact.sum() / max(phase.sum(), 1)),
        "energy_drawn_total": drawn,
        "energy_injected_total": injected,
        "tank_initial": trace.tank_initial_j,
        "tank_final": final,
        # What the tank's ceiling refused was neither stored nor drawn: it closes the balance.
        "energy_refused_total": trace.energy_refused_j,
        "tank_max": trace.tank_max_j,
        "accounting_error": trace.tank_initial_j + injected - drawn - trace.energy_refused_j - final,
        "valve_closed_at": float(t[closed[0]]) if closed.size else None,
        # The share of the skill done before the valve first closed, or before the episode
        # ended (a time limit, a fault): a skill cut short is not complete.
        "completed": min(
            float(t[closed[0]] / trace.time_s[-1]) if closed.size else 1.0, float(t[n - 1] / trace.time_s[-1])
        ),
        "unstable": trace.unstable,
        "fault": trace.fault,
        "sim_seconds": float(t[n - 1]),
        "wall_seconds": trace.wall_s,
    }
