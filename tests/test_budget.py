"""The budget protocol (tmskills.budget): what a rollout starts with and injects, run by the executor."""

from dataclasses import dataclass

import numpy as np
import pytest

from tmskills.budget import Budget, ScalarBudget
from tmskills.control import ContactWatch
from tmskills.envs.wiping import WipingEnv
from tmskills.errors import UserError
from tmskills.execute import execute_skill
from tmskills.skills.planner import line_across_centre

LINE_M = 0.12


@dataclass
class Trickle:
    """A budget written from scratch: 2 mJ in the tank, then 1 mJ before every third step."""

    tank_initial_j: float = 0.002
    contact_watch: ContactWatch | None = None
    resets: int = 0

    def reset(self):
        self.resets += 1
        self.asked = []

    def inject_j(self, k, info):
        self.asked.append(k)
        return 0.001 if k % 3 == 0 else 0.0


def test_a_scalar_budget_is_the_whole_energy_at_the_start_and_nothing_after():
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    env = WipingEnv("planar", 0.4)
    budget = ScalarBudget(2.0)
    trace = execute_skill(env, skill, budget)
    assert isinstance(budget, Budget) and trace.tank_initial_j == 2.0
    assert not trace.energy_injected_j.any()
    assert np.array_equal(trace.tank_energy_j, execute_skill(env, skill, tank_energy_j=2.0).tank_energy_j)
    with pytest.raises(UserError, match="finite and >= 0"):
        ScalarBudget(-1.0)


def test_the_executor_resets_a_budget_once_per_rollout_and_injects_what_it_says():
    # The tank receives exactly the budget's injections, asked for every step in order.
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    env = WipingEnv("planar", 0.4)
    budget = Trickle()
    first = execute_skill(env, skill, budget)
    assert budget.resets == 1 and budget.asked == list(range(1, len(skill)))
    assert first.tank_initial_j == 0.002
    assert np.array_equal(first.energy_injected_j[1:], [0.001 if k % 3 == 0 else 0.0 for k in budget.asked])
    second = execute_skill(env, skill, budget)
    assert budget.resets == 2 and np.array_equal(first.tank_energy_j, second.tank_energy_j)


def test_the_budgets_contact_watch_runs_unless_the_call_says_otherwise():
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    env = WipingEnv("planar_dropoff", 0.4, record_ticks=True)
    watched = execute_skill(env, skill, Trickle(tank_initial_j=1.0, contact_watch=ContactWatch()))
    unwatched = execute_skill(env, skill, Trickle(tank_initial_j=1.0, contact_watch=ContactWatch()), contact_watch=None)
    assert watched.halted_at_s is not None and unwatched.halted_at_s is None


def test_a_plain_function_is_refused_with_the_protocol_named():
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    with pytest.raises(TypeError, match=r"inject_j\(k, info\)"):
        execute_skill(WipingEnv("planar", 0.4), skill, lambda k, info: 0.0)
