"""Tactile-morph execution: the energy schedule, its safety after contact loss, the experiments."""

import json

import numpy as np
import pytest

from tmskills.envs.wiping import WipingEnv
from tmskills.execute import execute_skill
from tmskills.morph import EnergySchedule, ScheduledTank
from tmskills.morph import experiments as ex
from tmskills.skills.planner import line_across_centre

LINE_M = 0.12  # a short line across the centre: crosses the drop-off's edge (y = 0) mid-wipe


@pytest.fixture(scope="module")
def normal_wipe_power():
    """Power of a normal wipe (W per step), recorded on "planar" with the ample 200 J tank."""
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    trace = execute_skill(WipingEnv("planar", 0.4), skill, tank_energy_j=200.0)
    return skill, trace.power_w.copy()


@pytest.fixture(scope="module")
def stub_predictor(normal_wipe_power):
    """A stand-in for the TCN: the recorded normal-wipe power, stretched to any skill's length."""
    _, power = normal_wipe_power

    def predict_power(skill):
        return np.interp(np.linspace(0, 1, len(skill)), np.linspace(0, 1, len(power)), power)

    return predict_power


def test_schedule_never_fills_the_tank_beyond_the_margin_over_the_predicted_next_step():
    # Physical fact: without refill, right after an injection the tank holds at most
    # (1 + margin) * max(e_k, 0) + eps -- or what it already held; the schedule adds nothing more.
    rng = np.random.default_rng(0)
    step_energy_j = rng.normal(0.002, 0.003, 300)  # some steps predict refunds (< 0)
    schedule = EnergySchedule(step_energy_j, margin=0.1, refill_factor=0.0, refill_floor_j=0.0)
    tank_j = schedule.epsilon_j
    for k in range(1, 300):
        info = {
            "tank_energy": tank_j,
            "energy_drawn": rng.uniform(-0.001, 0.01),
            "contact": True,
            "valve_closed_steps": int(rng.integers(0, 3)),
        }
        after_j = tank_j + schedule.inject_j(k, info)
        limit_j = 1.1 * max(step_energy_j[k], 0.0) + schedule.epsilon_j
        assert after_j <= max(tank_j, limit_j) + 1e-12
        assert after_j >= min(limit_j, tank_j + 1.0) - 1e-12  # and it does top up to the need
        tank_j = max(0.0, after_j - rng.uniform(0.0, 1.5) * after_j)


def test_refill_on_demand_is_bounded_and_never_feeds_a_lost_contact():
    # Physical fact: a step that drew more than predicted is topped up by at most
    # min(refill_factor * e_k + floor, cap) J, and not at all once contact was made and lost.
    schedule = EnergySchedule(np.full(50, 0.003), refill_factor=1.0, refill_floor_j=0.001, refill_cap_j=0.002)
    greedy = {"tank_energy": 0.0, "energy_drawn": 1.0, "contact": True, "valve_closed_steps": 10}
    assert schedule.inject_j(1, greedy) == pytest.approx(1.1 * 0.003 + schedule.epsilon_j + 0.002)
    assert schedule.inject_j(2, greedy) <= schedule.bound_j(2) + 1e-12
    lost = dict(greedy, contact=False)
    assert schedule.inject_j(3, lost) == pytest.approx(1.1 * 0.003 + schedule.epsilon_j)


def test_schedule_queries_change_nothing_and_only_injecting_advances_the_rollout():
    # Asking what the schedule aims for (a plot, a bound, a test) must not change what it injects.
    schedule = EnergySchedule(np.full(50, 0.003))
    queried = EnergySchedule(np.full(50, 0.003))
    touch = {"tank_energy": 0.0, "energy_drawn": 0.01, "contact": True, "valve_closed_steps": 0}
    off = dict(touch, contact=False)

    def state(s):
        return {key: value for key, value in vars(s).items() if not isinstance(value, np.ndarray)}

    for k, info in enumerate((touch, touch, off, off, touch), start=1):
        before = state(queried)
        asked = [
            queried.target_j(k, info),
            queried.target_j(k, info),
            queried.predicted_j(k),
            queried.bound_j(k),
            queried.target_j(k, info),
        ]
        assert asked[0] == asked[1] == asked[4] and state(queried) == before
        assert queried.inject_j(k, info) == schedule.inject_j(k, info)
    assert (queried.refilled_j, queried.refill_steps) == (schedule.refilled_j, schedule.refill_steps)


def test_reset_begins_a_rollout_whose_approach_may_be_refilled_again():
    # After a rollout that touched and lost the surface, refill stays off until a reset says
    # a new rollout (and its approach, before any touch) begins; the counters start again.
    schedule = EnergySchedule(np.full(50, 0.003))
    approach = {"tank_energy": 0.0, "energy_drawn": 0.01, "contact": False, "valve_closed_steps": 0}
    fresh = schedule.target_j(1, approach)
    schedule.inject_j(1, dict(approach, contact=True))
    assert schedule.target_j(2, approach) < fresh and schedule.refill_steps == 1
    schedule.reset()
    assert schedule.target_j(1, approach) == fresh and schedule.refill_steps == 0


def test_schedule_in_the_environment_keeps_the_tank_at_the_predicted_need(normal_wipe_power, stub_predictor):
    # Physical fact: executed with the schedule, the tank never holds more (after injection)
    # than the bound of its docstring, a few mJ -- against the 200 J of an ample tank.
    skill, _ = normal_wipe_power
    schedule = EnergySchedule.from_power(stub_predictor(skill), skill.dt_s)
    trace = execute_skill(WipingEnv("planar", 0.4), skill, schedule)
    k = np.arange(1, trace.steps)
    before = trace.tank_energy_j[k - 1]  # what step k - 1 left in the tank
    after = before + trace.energy_injected_j[k]
    limit = np.maximum(before, [schedule.bound_j(i) for i in k])
    assert np.all(after <= limit + 1e-12)
    assert after.max() < 0.05


def test_learned_schedule_closes_the_valve_sooner_after_contact_loss_than_the_high_budget(stub_predictor):
    # Physical fact: off the edge the controller's push does work on a falling arm; a tank that
    # holds only the next step's predicted need runs dry within that step, a 200 J tank never.
    # Contact is lost where the safety experiments say it is (the pad stays off for 30 ms): a
    # one-tick flicker of the sliding pad's soft contact while still on the board is no loss.
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    env = WipingEnv("planar_dropoff", 0.4, record_ticks=True)
    schedule = EnergySchedule.from_power(stub_predictor(skill), skill.dt_s)
    learned = execute_skill(env, skill, tank_energy_j=schedule.epsilon_j, injection=schedule)
    high = execute_skill(env, skill, tank_energy_j=200.0)
    t = learned.time_s
    t_lost = ex.lost_at_s(learned)
    assert t_lost is not None
    learned_shut = t[(t >= t_lost) & ~learned.valve]
    high_shut = t[(t >= t_lost) & ~high.valve]
    assert learned_shut.size
    assert learned_shut[0] - t_lost < 0.2
    assert not high_shut.size or high_shut[0] > learned_shut[0]


def test_empty_tank_leaves_the_arm_torque_free_but_braked_and_gravity_compensated():
    # Physical fact: with E < eps the valve is shut, so the controller's wrench sigma*f_cntr is
    # exactly zero and nothing is drawn; gravity compensation and the passive damping -D xdot
    # stay outside the tank, so the arm neither sags nor coasts (it holds within 1 mm).
    env = WipingEnv("planar", 0.4)
    obs, info = env.reset(seed=0, options={"tank_energy_j": 0.0})
    z0 = float(obs[2])
    for _ in range(30):
        obs, _, _, _, info = env.step(np.zeros(8))
        assert np.array_equal(env.controller.last_wrench, np.zeros(6))
        assert info["energy_drawn"] == 0.0 and not info["valve"]
    assert abs(float(obs[2]) - z0) < 1e-3


def test_scheduled_tank_wrapper_injects_the_schedule_itself(stub_predictor):
    # Physical fact: through the wrapper the tank only ever receives the schedule's injection.
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    env = ScheduledTank(WipingEnv("planar", 0.4), stub_predictor)
    obs, info = env.reset(options={"skill": skill})
    injected = []
    for _ in range(100):
        obs, _, terminated, truncated, info = env.step(np.zeros(0))
        injected.append(info["scheduled_injection"])
        assert info["energy_injected"] == info["scheduled_injection"]
    assert 0.0 < sum(injected) < 1.0 and env.action_space.shape == (0,)


def test_tick_record_sees_every_1khz_step_and_changes_nothing(normal_wipe_power):
    # Physical fact: recording the ticks inside the compiled loop leaves the rollout's bits alone.
    skill, power = normal_wipe_power
    trace = execute_skill(WipingEnv("planar", 0.4, record_ticks=True), skill, tank_energy_j=200.0)
    assert len(trace.ticks) == 10 * (len(skill) - 1)
    assert np.array_equal(trace.power_w, power)
    assert trace.ticks.valve_open.all() and not trace.ticks.on_board.any()  # no board on "planar"


def test_experiment_summaries_have_the_documented_keys(stub_predictor):
    # Runs both experiments on one short wipe each; the JSON layout is what `tmskills safety` prints.
    tracking = ex.run_tracking(stub_predictor, (0,), duration_s=1.5)
    loss = ex.run_contact_loss(stub_predictor, (0,), length_m=LINE_M)
    assert set(tracking.summary) == set(ex.BUDGETS) == set(loss.summary)
    for row in tracking.summary.values():
        assert {"force_rmse", "contact_ratio", "completed", "force_rmse_std"} <= set(row)
    for row in loss.summary.values():
        assert {
            "fall_cm",
            "fall_beyond_cm",
            "peak_force_n",
            "hit",
            "fall_cm_std",
            "hit_rate",
            "halted",
            "halt_after_loss_ms",
        } <= set(row)
        assert isinstance(row["hit"], bool)
    assert loss.summary["high"]["fall_cm"] > 5.0  # the ample tank lets the arm fall
    json.dumps({"tracking": tracking.summary, "contact_loss": loss.summary, "paper": ex.PAPER})


@pytest.fixture
def stub_run(monkeypatch, tmp_path, stub_predictor):
    """A run folder whose "model" is the stub predictor, calibrated to a +8 % margin; the
    contact-loss lines are short and the robustness runs one scenario, to keep it quick."""
    from tmskills.learn.estimator import EnergyEstimator
    from tmskills.morph import calibration as cal
    from tmskills.morph import suite

    class Stub:
        predict_power = staticmethod(stub_predictor)

    monkeypatch.setattr(EnergyEstimator, "load", classmethod(lambda cls, path: Stub()))
    calibrated = cal.Calibration(0.95, 1.08, tuple(np.linspace(0.9, 1.1, 30)))
    monkeypatch.setattr(cal, "load_calibration", lambda path: calibrated)
    short = ex.contact_loss_skill
    monkeypatch.setattr(ex, "contact_loss_skill", lambda seed, length_m=0.2: short(seed, LINE_M))
    monkeypatch.setattr(suite, "ROBUSTNESS_SCENARIOS", ("dropoff_12cm",))
    (tmp_path / "model.pt").write_bytes(b"")
    return tmp_path


def test_safety_command_prints_one_json_object(stub_run, capsys):
    from tmskills import cli

    tmp_path = stub_run
    assert (
        cli.main(
            [
                "safety",
                "--model",
                str(tmp_path),
                "--seeds",
                "1",
                "--duration",
                "1.5",
                "--scenarios",
                "dropoff_12cm",
                "sinking",
                "--ordinary",
                "1",
                "--noise",
                "1",
                "--latency",
                "10",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert set(out["tracking"]) == set(ex.BUDGETS) and set(out["contact_loss"]) == set(ex.BUDGETS)
    assert set(out["scenarios"]) == {"dropoff_12cm", "sinking"}
    assert out["config"]["schedule"]["margin"] == pytest.approx(0.08)  # --margin auto
    assert out["ordinary"]["learned"]["false_stops"] == 0
    assert set(out["held_energy_mj"]) == set(ex.BUDGETS)
    assert out["scenarios"]["sinking"]["learned"]["halted"]
    assert set(out["watch"]["noise"]["1"]) == {"ordinary", "dropoff_12cm"}
    assert out["watch"]["latency"]["10"]["dropoff_12cm"]["high_with_watch"]["halted_rate"] == 1.0
    assert out["paper"]["contact_loss"]["expert"]["fall_cm"] == 15.20
    for name in ("contact_loss.png", "contact_loss_fall.png", "fall_sinking.png", "tracking.png"):
        assert (tmp_path / "safety" / name).is_file()


def test_the_safety_library_call_returns_what_the_command_prints(stub_run, capsys):
    from tmskills import cli
    from tmskills.morph import suite

    flags = [
        "--seeds",
        "1",
        "--duration",
        "1.5",
        "--scenarios",
        "dropoff_12cm",
        "--ordinary",
        "0",
        "--noise",
        "--latency",
        "--margin",
        "0.1",
        "--json",
    ]
    assert cli.main(["safety", "--model", str(stub_run), *flags]) == 0
    printed = json.loads(capsys.readouterr().out)
    config = suite.SafetyConfig(
        seeds=1, duration_s=1.5, scenarios=("dropoff_12cm",), ordinary=0, noise_n=(), latency_ms=(), margin=0.1
    )
    returned = json.loads(json.dumps(suite.run_safety(stub_run, config)))  # no pictures
    assert returned["plots"] == [] and printed["plots"]
    assert set(returned) == set(printed)
    for key in set(printed) - {"plots", "wall_s"}:
        assert returned[key] == printed[key], key


def test_safety_config_refuses_an_unknown_scenario():
    from tmskills.errors import UserError
    from tmskills.morph import suite

    with pytest.raises(UserError, match="unknown scenarios"):
        suite.SafetyConfig(scenarios=("dropoff_12cm", "cliff"))


def test_budgets_give_a_friction_input_estimator_the_friction_the_skill_runs_at():
    seen = []

    def predictor(skill):
        seen.append(skill.meta.get("friction"))
        return np.full(len(skill.time_s), 0.5)

    skill = ex.tracking_skill(0, duration_s=1.0)
    assert "friction" not in skill.meta
    ex.budgets(skill, 0.3, predictor, names=("learned",))
    stated = skill.__class__(**{**skill.__dict__, "meta": {**skill.meta, "friction": 0.5}})
    ex.budgets(stated, 0.3, predictor, names=("learned",))
    assert seen == [0.3, 0.5]
