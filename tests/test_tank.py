"""The energy tank: exact bookkeeping, the valve, and that it charges what the torques delivered."""

import mujoco
import numpy as np
import pytest

from tmskills.control import UficGains
from tmskills.envs.wiping import WipingEnv


@pytest.fixture(scope="module")
def env():
    e = WipingEnv(surface="planar", friction=0.4)
    yield e
    e.close()


def test_accounting_is_exact_over_a_rollout_with_injections(env):
    """E(0) + sum(injected) - sum(drawn) = E(T), to floating-point precision."""
    rng = np.random.default_rng(0)
    e0 = 0.05
    env.reset(seed=0, options={"tank_energy_j": e0})
    injected = drawn = 0.0
    action = np.zeros(8)
    for _ in range(150):
        action[7] = rng.uniform(0.0, 0.004)
        action[1] = 0.0005  # slide sideways so the controller does work
        _, _, _, _, info = env.step(action)
        injected += info["energy_injected"]
        drawn += info["energy_drawn"]
    assert drawn > 0.01, "the controller should have done measurable work"
    assert abs(e0 + injected - drawn - info["tank_energy"]) < 1e-12


def test_reported_power_is_energy_drawn_per_step(env):
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(8))
    assert info["power"] == pytest.approx(info["energy_drawn"] / env.control_period_s, rel=1e-12)


def test_empty_tank_makes_the_controller_output_exactly_zero(env):
    """sigma = 0: no Cartesian command, no energy drawn, the tank stays empty; the torque is
    gravity compensation plus the passive damping only."""
    env.reset(seed=0, options={"tank_energy_j": 0.0})
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([0, 0.002, 0, 0, 0, 0, 0, 0.0]))
        assert np.all(env.controller.last_wrench == 0.0)
        assert info["energy_drawn"] == 0.0 and info["tank_energy"] == 0.0
        assert info["valve"] is False and info["valve_closed_steps"] == env.substeps


def test_tank_charges_the_power_the_motor_torques_delivered(env):
    """Independent check: qdot^T (tau - tau_bias - tau_passive) over one 1 kHz step equals the
    power the tank was charged."""
    env.reset(seed=0)
    action = np.array([0, 0.003, 0, 0, 0, 0, 0, 0.0])
    for _ in range(60):  # get into contact and sliding
        env.step(action)
    m, d, c, ctl = env.model, env.data, env.cell, env.controller
    qvel = d.qvel[:7].copy()
    ref = env._reference_slice(np.zeros(8))
    stats = ctl.run(d, ref[0][:1], ref[1][:1], ref[2][:1], np.full(1, ref[3]))
    jac = np.zeros((6, m.nv))
    mujoco.mj_jacSite(m, d, jac[:3], jac[3:], c.tcp_site)  # kinematics of that step
    J = jac[:, :7]
    R = d.site_xmat[c.tcp_site].reshape(3, 3)
    gains = UficGains()
    D = np.zeros((6, 6))
    D[:3, :3] = R @ np.diag(gains.damping_trans) @ R.T
    D[3:, 3:] = R @ np.diag(gains.damping_rot) @ R.T
    tau_passive = J.T @ (-D @ (J @ qvel))
    tau_controller = d.ctrl[:7] - d.qfrc_bias[:7] - tau_passive
    delivered = qvel @ tau_controller
    assert stats.saturated_steps == 0
    assert abs(delivered) > 1e-3
    assert stats.mean_power_w == pytest.approx(delivered, rel=1e-9, abs=1e-12)


def test_low_tank_closes_the_valve_and_the_force_collapses():
    """With 0.03 J (the paper's low budget) the valve shuts early and the pad stops pressing."""
    env = WipingEnv(surface="planar", friction=0.4)
    env.reset(seed=0, options={"tank_energy_j": 0.03})
    forces, valves = [], []
    action = np.array([0, 0.0005, 0, 0, 0, 0, 0, 0.0])
    for _ in range(300):
        _, _, _, _, info = env.step(action)
        forces.append(info["normal_force"])
        valves.append(info["valve"])
    assert not all(valves), "the valve must close"
    first_closed = valves.index(False)
    assert first_closed < 250
    assert np.mean(forces[-50:]) < 1.0


def test_negative_injection_is_rejected(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="injected energy"):
        env.controller.run(env.data, *env._reference_slice(np.zeros(8))[:3], np.full(10, 5.0), inject_j=-1.0)


@pytest.mark.parametrize(
    "action",
    [
        np.array([0, 0, 0, 0, 0, 0.025, 0, 0.0]),  # spin the tool 0.025 rad per step (was -0.157 J)
        np.array([0, 0, 0.01, 0, 0, 0, 0, 0.0]),  # lift the target 1 cm per step (was -0.52 J)
        np.array([0.01, -0.01, -0.01, 0.025, -0.025, 0.025, 20.0, 0.0]),  # everything at its bound
    ],
)
def test_bounded_actions_never_drive_the_tank_below_zero(env, action):
    """A tick is paid at most what the tank holds, so E >= 0 at every step, and the
    accounting stays exact (what was drawn is what the controller released)."""
    e0 = 0.05
    env.reset(seed=0, options={"tank_energy_j": e0})
    injected = drawn = 0.0
    lowest = np.inf
    for k in range(120):
        action[7] = 0.003 if k % 3 == 0 else 0.0  # refill now and then, as a schedule would
        _, _, terminated, _, info = env.step(action)
        injected += info["energy_injected"]
        drawn += info["energy_drawn"]
        lowest = min(lowest, env.controller.tank_energy_j)
        if terminated:
            break
    assert lowest >= 0.0
    assert drawn > 0.05, "the test must actually empty the tank"
    assert abs(e0 + injected - drawn - info["tank_energy"]) < 1e-12


def test_a_tank_pushed_above_its_ceiling_stays_there_and_counts_what_it_refused():
    """E <= E_max: injections beyond the ceiling are not stored; E(0) + injected - drawn -
    refused = E(T), and the tank holds exactly E_max while it is pushed against it."""
    env = WipingEnv(surface="planar", friction=0.4, gains=UficGains(tank_max_j=0.5))
    try:
        env.reset(seed=0, options={"tank_energy_j": 0.1})
        assert env.controller.tank_max_j == 0.5
        injected = drawn = 0.0
        action = np.zeros(8)
        action[7] = 0.2  # 0.2 J a step: over the ceiling after two steps
        for _ in range(20):
            _, _, _, _, info = env.step(action)
            injected += info["energy_injected"]
            drawn += info["energy_drawn"]
        refused = env.controller.energy_refused_j
        assert info["tank_energy"] == 0.5
        assert refused > 3.0  # 4 J injected, 0.4 J room, little drawn
        assert abs(0.1 + injected - drawn - refused - info["tank_energy"]) < 1e-12
        # A new episode starts with nothing refused; a start above the ceiling is its ceiling.
        env.reset(seed=0, options={"tank_energy_j": 2.0})
        assert env.controller.energy_refused_j == 0.0 and env.controller.tank_max_j == 2.0
    finally:
        env.close()


def test_energy_pushed_back_into_a_full_tank_is_refused():
    """Negative power (the environment does work on the controller) fills the tank up to its
    ceiling, never beyond: the compiled tick on its own, with a twist against f_cntr."""
    from tmskills.control import ufic

    params = UficGains(tank_max_j=1.0).pack(0.0, (0.0, 0.0, 0.0), 0.001)
    state = np.zeros(ufic.N_STATE)
    state[ufic.S_ENERGY] = 0.999
    v, f_cntr = np.array([-1.0, 0, 0, 0, 0, 0]), np.array([5.0, 0, 0, 0, 0, 0])  # -5 W
    qd, tau_null = np.zeros(7), np.zeros(7)
    sigma, drawn = ufic._tank_tick(state, params, v, f_cntr, qd, tau_null)
    assert sigma == 1.0 and drawn == pytest.approx(-0.005)
    assert state[ufic.S_ENERGY] == 1.0 and state[ufic.S_REFUSED] == pytest.approx(0.004)
    state[ufic.S_ENERGY] = 0.5  # below the ceiling: nothing refused, all stored
    ufic._tank_tick(state, params, v, f_cntr, qd, tau_null)
    assert state[ufic.S_ENERGY] == pytest.approx(0.505) and state[ufic.S_REFUSED] == pytest.approx(0.004)


def test_a_rollouts_summary_counts_what_the_ceiling_refused_and_still_balances():
    """execute_skill + summarize: a budget that injects past the ceiling leaves the tank at
    E_max, the summary names the refused energy and the ceiling, and the balance closes."""
    from tmskills.budget import ScalarBudget
    from tmskills.execute import execute_skill, summarize
    from tmskills.skills.planner import line_across_centre

    class Flooding(ScalarBudget):
        def inject_j(self, k, info):
            return 0.2  # 0.2 J a step: over a 1 J ceiling within a few steps

    env = WipingEnv(surface="planar", friction=0.4, gains=UficGains(tank_max_j=1.0))
    try:
        skill = line_across_centre("planar", length_m=0.05)
        s = summarize(execute_skill(env, skill, Flooding(0.5), contact_watch=None))
    finally:
        env.close()
    assert s["tank_max"] == 1.0 and s["tank_final"] <= 1.0
    assert s["energy_refused_total"] > 0.5 * s["energy_injected_total"]
    assert abs(s["accounting_error"]) < 1e-9
