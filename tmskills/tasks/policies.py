"""Scripted baselines for the task environments, with one interface: ``reset(env, obs, info)``
at an episode's start, then ``act(obs, info) -> action`` every step.

* :class:`RandomPolicy`, :class:`ConstantPolicy` (the zero action): for both tasks.
* :class:`ZigzagPolicy`: ``WipeDirt-v1``'s planned zigzag over the whole dirty square,
  blind to where the dirt is.
* :class:`BudgetPolicy`: ``TankSchedule-v1``'s scalar budgets (the paper's baselines: the
  whole budget in the tank at the start, nothing injected).
* :class:`SchedulePolicy`: ``TankSchedule-v1``'s learned schedule (the paper's method,
  :class:`tmskills.morph.EnergySchedule` from an estimator's predicted power), or another
  schedule of :data:`tmskills.morph.budgets.BUDGETS`.

Both follow a :class:`tmskills.budget.Budget` (:class:`InjectionPolicy`): reset with the
episode, each step the action that injects what it says.

:func:`run_episode` runs one episode of a policy; :func:`as_policy` wraps a Stable-Baselines3
model (anything with ``predict(obs, deterministic=True)``).
"""

from __future__ import annotations

import numpy as np

from tmskills.budget import Budget, ScalarBudget
from tmskills.cell import linalg
from tmskills.morph.budgets import PowerPredictor, Rollout, make_budget
from tmskills.tasks.base import range_to_unit
from tmskills.tasks.wipe_dirt import OBS_SLICES as DIRT_OBS


class Policy:
    """A policy over one environment's episodes."""

    name = "policy"
    reset_options: dict | None = None  # options the episode's reset needs (a tank budget)

    def reset(self, env, obs, info) -> None:  # noqa: D401 - an episode begins
        pass

    def act(self, obs, info) -> np.ndarray:
        raise NotImplementedError


class RandomPolicy(Policy):
    """Uniform actions from the action space, seeded."""

    name = "random"

    def __init__(self, action_space, seed: int = 0):
        self.space = action_space
        self.space.seed(int(seed))

    def act(self, obs, info):
        return self.space.sample()


class ConstantPolicy(Policy):
    """The same action every step (``ConstantPolicy.zero(space)``: the zero action)."""

    def __init__(self, action: np.ndarray, name: str = "constant"):
        self.action = np.asarray(action, dtype=np.float32)
        self.name = name

    @classmethod
    def zero(cls, action_space) -> ConstantPolicy:
        return cls(np.zeros(action_space.shape, dtype=np.float32), "zero")

    def act(self, obs, info):
        return self.action.copy()


class ModelPolicy(Policy):
    """A trained model's action (SB3's ``model.predict``): the distribution's mode
    (``deterministic=True``, the usual evaluation) or a sample from it (as in training)."""

    def __init__(self, model, name: str = "trained", deterministic: bool = True):
        self.model, self.name, self.deterministic = model, name, bool(deterministic)

    def act(self, obs, info):
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return action


def as_policy(model, name: str = "trained", deterministic: bool = True) -> ModelPolicy:
    return ModelPolicy(model, name, deterministic)


# --------------------------------------------------------------------------- WipeDirt-v1
class ZigzagPolicy(Policy):
    """``WipeDirt-v1``'s scripted baseline: a raster over the whole dirty square, dirt-blind.

    Lanes along y, ``lane_spacing_m`` apart (below the pad's 40 mm), from the corner nearest
    the start; full speed between waypoints, pressing ``force_n``. It steers the target
    (observation 4-5) so it follows the same path whatever the physics does.
    """

    name = "zigzag"

    def __init__(self, force_n: float = 5.0, lane_spacing_m: float = 0.034, inset_m: float = 0.015):
        self.force_n, self.spacing, self.inset = float(force_n), float(lane_spacing_m), float(inset_m)

    def reset(self, env, obs, info):
        task = env.unwrapped
        self.half = task.region_m / 2
        self.step_m = task.speed_max_m_s * task.policy_period_s
        self.force_a = range_to_unit(self.force_n, *task.force_range_n)
        edge = self.half - self.inset
        n_lanes = int(np.ceil(2 * edge / self.spacing - 1e-9)) + 1
        xs = np.linspace(-edge, edge, n_lanes)
        points = []
        for k, x in enumerate(xs):
            ys = (-edge, edge) if k % 2 == 0 else (edge, -edge)
            points += [(x, ys[0]), (x, ys[1])]
        path = np.array(points)
        start = obs[DIRT_OBS["target_xy"]] * self.half
        # Begin at the corner nearest the start: mirror the raster there.
        self.waypoints = path * np.where(start < 0, -1.0, 1.0)
        self.index = 0

    def act(self, obs, info):
        target = obs[DIRT_OBS["target_xy"]].astype(float) * self.half
        while self.index < len(self.waypoints) - 1 and linalg.norm(self.waypoints[self.index] - target) < 0.002:
            self.index += 1
        delta = self.waypoints[self.index] - target
        dist = float(linalg.norm(delta))
        speed = min(1.0, dist / self.step_m) if dist > 1e-9 else 0.0
        direction = delta / dist if dist > 1e-9 else np.zeros(2)
        # Per-axis velocities saturate at 1: scale the direction so its larger component is `speed`.
        peak = max(np.abs(direction).max(), 1e-9)
        return np.array([*(direction / peak * speed), self.force_a], dtype=np.float32)


# ----------------------------------------------------------------------- TankSchedule-v1
class InjectionPolicy(Policy):
    """Follows a budget through an episode: ``budget_for`` makes it from the episode's skill
    at reset, and each step's action injects what its ``inject_j`` says.

    The tank starts as the env's reset sets it (``reset_options``): the skill is drawn in that
    reset, so the budget's ``tank_initial_j`` cannot go into it.
    """

    def budget_for(self, task) -> Budget:
        raise NotImplementedError

    def reset(self, env, obs, info):
        self.task = env.unwrapped
        self.budget = self.budget_for(self.task)
        self.budget.reset()
        self.k = 0

    def act(self, obs, info):
        self.k += 1
        inject = self.budget.inject_j(self.k, info)
        return np.array([self.task.action_for(inject)], dtype=np.float32)


class BudgetPolicy(InjectionPolicy):
    """A scalar budget: the tank starts with ``energy_j`` (or the expert's estimate of the
    episode's skill at the episode's friction, ``energy_j="expert"``) and nothing is injected
    (action -1)."""

    def __init__(self, name: str, energy_j: float | str):
        self.name = name
        self.reset_options: dict = {"tank_energy_j": energy_j}

    def budget_for(self, task) -> Budget:
        energy_j = self.reset_options["tank_energy_j"]
        if energy_j == "expert":
            return make_budget("expert", Rollout(task.skill, task.physics["friction"]))
        return ScalarBudget(energy_j)


class SchedulePolicy(InjectionPolicy):
    """The learned schedule: each step injects what :class:`tmskills.morph.EnergySchedule`
    says, from the estimator's predicted power of the episode's skill (the paper's
    tactile-morph execution); ``budget`` names another schedule of
    :data:`tmskills.morph.budgets.BUDGETS`.

    The tank starts at the valve threshold (the env's default); an injection above the env's
    per-step cap (0.05 J) is clipped to it.
    """

    name = "tcn schedule"

    def __init__(
        self, predict_power: PowerPredictor, name: str = "tcn schedule", budget: str = "learned", **schedule_options
    ):
        self.predict_power, self.name, self.budget_name = predict_power, name, budget
        self.options = schedule_options

    def budget_for(self, task) -> Budget:
        return make_budget(
            self.budget_name, Rollout(task.skill, task.physics["friction"], self.predict_power, self.options)
        )


def run_episode(env, policy: Policy, seed: int, options: dict | None = None) -> dict:
    """One episode of ``policy`` on ``env`` from ``reset(seed=seed)`` (with ``options`` and the
    policy's own reset options); sums of the reward terms and the last info."""
    merged = {**(options or {}), **(policy.reset_options or {})}
    obs, info = env.reset(seed=seed, options=merged or None)
    policy.reset(env, obs, info)
    total, steps = 0.0, 0
    terms: dict[str, float] = {}
    infos = []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
        total += float(reward)
        steps += 1
        for key, value in info.items():
            if key.startswith("reward_"):
                terms[key] = terms.get(key, 0.0) + float(value)
        infos.append(info)
        if terminated or truncated:
            return {
                "return": total,
                "terms": terms,
                "steps": steps,
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "last_info": info,
                "infos": infos,
            }


__all__ = [
    "BudgetPolicy",
    "ConstantPolicy",
    "InjectionPolicy",
    "ModelPolicy",
    "Policy",
    "RandomPolicy",
    "SchedulePolicy",
    "ZigzagPolicy",
    "as_policy",
    "run_episode",
]
