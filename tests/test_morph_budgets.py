"""The budgets by name (tmskills.morph.budgets): one registry for the experiments, the RL wrapper
and the tank task's baselines."""

from dataclasses import dataclass

import numpy as np
import pytest

from tmskills.control import ContactWatch
from tmskills.envs.wiping import WipingEnv
from tmskills.expert import expert_power_w
from tmskills.morph import BUDGETS, EnergySchedule, Rollout, ScalarBudget, ScheduledTank, make_budget
from tmskills.morph import experiments as ex
from tmskills.skills.planner import line_across_centre
from tmskills.tasks import TankScheduleEnv
from tmskills.tasks.policies import SchedulePolicy, run_episode

LINE_M = 0.12


def predict_power(skill):
    return 3 * expert_power_w(skill, 0.4)  # a stand-in for the TCN


@dataclass
class TopUp:
    """A new schedule: before each step, top the tank up to 5 mJ, until the watch halts."""

    level_j: float = 0.005
    tank_initial_j: float = 0.0
    contact_watch: ContactWatch | None = ContactWatch()

    def reset(self):
        pass

    def inject_j(self, k, info):
        return 0.0 if info.get("halted") else max(0.0, self.level_j - info["tank_energy"])


@pytest.fixture
def top_up(monkeypatch):
    monkeypatch.setitem(BUDGETS, "top_up", lambda rollout: TopUp())  # the one registry line
    return "top_up"


def test_the_registry_makes_the_papers_budgets_and_the_learned_ones_from_one_prediction():
    calls = []

    def counted(skill):
        calls.append(skill)
        return predict_power(skill)

    skill = ex.tracking_skill(0, duration_s=1.0)
    made = ex.budgets(skill, 0.4, counted)
    assert list(made) == ["low", "high", "expert", "learned", "learned_no_detector"] == list(BUDGETS)
    assert [made[n].tank_initial_j for n in ("low", "high")] == [0.03, 200.0]
    assert isinstance(made["expert"], ScalarBudget) and made["expert"].tank_initial_j > 0.0
    assert made["learned"].contact_watch is not None and made["learned_no_detector"].contact_watch is None
    assert len(calls) == 1


def test_an_unknown_budget_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="known: .*'learned_no_detector'"):
        make_budget("generous", Rollout(ex.tracking_skill(0, duration_s=1.0), 0.4))


def test_a_schedule_registered_in_one_line_runs_in_the_contact_loss_experiment(top_up):
    # Its watch halts the fall off the edge, as the learned schedule's does.
    result = ex.run_scenario(
        "dropoff_12cm", predict_power, (0,), names=(top_up, "high"), skill_fn=lambda s: ex.contact_loss_skill(s, LINE_M)
    )
    assert set(result.summary) == {top_up, "high"}
    assert result.summary[top_up]["halted"] and not result.summary["high"]["halted"]
    assert top_up in ex.budgets(ex.contact_loss_skill(0, LINE_M), 0.4, predict_power)  # one of all


def test_a_registered_schedule_fills_the_rl_wrappers_tank(top_up):
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    env = ScheduledTank(WipingEnv("planar", 0.4), predict_power, budget=top_up)
    _, info = env.reset(options={"skill": skill})
    for _ in range(50):
        tank_j = info["tank_energy"]
        _, _, _, _, info = env.step(np.zeros(0))
        assert info["scheduled_injection"] == max(0.0, 0.005 - tank_j)
    assert isinstance(env.schedule, TopUp)


def test_a_registered_schedule_is_a_tank_task_baseline(top_up):
    # Through the task's cubic map of a float32 action the tank receives the schedule's injection.
    policy = SchedulePolicy(predict_power, name="top up", budget=top_up)
    infos = run_episode(TankScheduleEnv(n_skills=8), policy, seed=0)["infos"]
    for before, after in zip(infos, infos[1:]):
        wanted_j = max(0.0, 0.005 - before["tank_energy"])
        assert after["energy_injected"] == pytest.approx(wanted_j, rel=1e-5, abs=1e-12)


def test_the_learned_schedule_is_the_default_of_the_wrapper_and_the_task_baseline():
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    env = ScheduledTank(WipingEnv("planar", 0.4), predict_power)
    env.reset(options={"skill": skill})
    assert isinstance(env.schedule, EnergySchedule)
    task = TankScheduleEnv(n_skills=8)
    policy = SchedulePolicy(predict_power)
    obs, info = task.reset(seed=0)
    policy.reset(task, obs, info)
    assert isinstance(policy.budget, EnergySchedule)
