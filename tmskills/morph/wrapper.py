"""A Gymnasium wrapper whose tank is filled by an energy schedule, not by the agent.

``ScheduledTank(WipingEnv(...), predict_power)`` wraps :class:`tmskills.envs.InjectionOnly`:
at every reset it predicts the skill's power, makes the schedule ``budget`` names (the
learned :class:`EnergySchedule` by default; :mod:`tmskills.morph.budgets`), resets it, and
from then on injects what the schedule says; the schedule's contact watch (on by default)
runs in the environment's 1 kHz loop and halts the skill if the surface is lost
(``info["halted"]``). Nothing is left to choose, so the action space is empty: step with
``np.zeros(0)``.
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from tmskills.budget import Budget
from tmskills.envs.wiping import InjectionOnly, WipingEnv
from tmskills.morph.budgets import PowerPredictor, Rollout, make_budget
from tmskills.skill import Skill


class ScheduledTank(gym.Wrapper, RecordConstructorArgs):
    """Executes the reset's skill with the tank filled step by step from ``predict_power``.

    ``predict_power`` is e.g. ``EnergyEstimator.load(path).predict_power``; ``schedule_options``
    go to :meth:`EnergySchedule.from_power` (``margin`` or ``calibration``, ``lookahead_steps``,
    ``refill_factor``, ``refill_cap_j``, ``contact_watch``). ``budget`` names the schedule in
    :data:`tmskills.morph.budgets.BUDGETS` (a scalar budget injects nothing: no use here). The
    tank starts empty unless ``options["tank_energy_j"]`` says otherwise. ``skill`` (optional)
    is executed when ``reset`` is given none and the env holds none (so ``gym.make(env.spec)``
    and Gymnasium's ``check_env`` can reset a rebuilt copy). ``info["scheduled_injection"]`` is
    the energy injected before the step (J).
    """

    def __init__(
        self,
        env: gym.Env,
        predict_power: PowerPredictor,
        skill: Skill | None = None,
        budget: str = "learned",
        **schedule_options,
    ):
        RecordConstructorArgs.__init__(
            self, predict_power=predict_power, skill=skill, budget=budget, **schedule_options
        )
        self.default_skill = skill
        self.budget_name = budget
        # An env already narrowed to the injection (as gym.make(spec) rebuilds it) is used as is.
        gym.Wrapper.__init__(self, env if isinstance(env, InjectionOnly) else InjectionOnly(env))
        self.predict_power = predict_power
        self.schedule_options = schedule_options
        self.action_space = spaces.Box(0.0, 0.0, shape=(0,), dtype=np.float64)
        self.schedule: Budget | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = {"tank_energy_j": 0.0, **(options or {})}
        sim = cast(WipingEnv, self.env.unwrapped)
        if "skill" not in options and sim.skill is None and self.default_skill is not None:
            options["skill"] = self.default_skill
        skill = options.get("skill", sim.skill)
        if skill is None:
            raise ValueError("ScheduledTank needs a skill: reset(options={'skill': skill})")
        friction = sim.cell.friction
        self.schedule = make_budget(
            self.budget_name, Rollout(skill, friction, self.predict_power, self.schedule_options)
        )
        self.schedule.reset()
        if self.schedule.contact_watch is not None:
            options.setdefault("contact_watch", self.schedule.contact_watch)
        obs, info = self.env.reset(seed=seed, options=options)
        self._k, self._info = 0, info
        return obs, info

    def step(self, action=None):
        if self.schedule is None:
            raise RuntimeError("call reset() before step()")
        self._k += 1
        inject_j = self.schedule.inject_j(self._k, self._info)
        obs, reward, terminated, truncated, info = self.env.step(np.array([inject_j]))
        self._info = info
        return obs, reward, terminated, truncated, {**info, "scheduled_injection": inject_j}
