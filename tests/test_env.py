"""The Gymnasium environment: API conformance, determinism, vector use, force tracking."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tmskills  # noqa: F401  (registers tmskills/Wiping-v0)
from tmskills.envs.wiping import (
    ACTION_FORCE,
    ACTION_INJECT,
    ACTION_LAYOUT,
    ACTION_SLICES,
    OBS_SLICES,
    InjectionOnly,
    WipingEnv,
)


@pytest.mark.parametrize("surface", ["planar", "inclined", "curved"])
def test_env_checker_passes_on_every_surface(surface):
    env = gym.make("tmskills/Wiping-v0", surface=surface, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the low-level simulator keeps physical units (the tasks do not)
        check_env(env.unwrapped, skip_render_check=False)
    env.close()


def _rollout(env, seed, steps=40):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [obs]
    for _ in range(steps):
        a = rng.uniform(env.action_space.low, env.action_space.high) * 0.2
        obs, r, term, trunc, info = env.step(a)
        out.append(np.append(obs, [r, info["tank_energy"]]))
    return np.concatenate(out)


def test_same_seed_same_rollout_bit_for_bit():
    """Seeding fixes everything: two environments, same seed and actions, identical bits."""
    a = WipingEnv(surface="planar", reset_noise_scale=0.01)
    b = WipingEnv(surface="planar", reset_noise_scale=0.01)
    ra, rb = _rollout(a, seed=7), _rollout(b, seed=7)
    assert np.array_equal(ra, rb)
    assert not np.array_equal(ra, _rollout(a, seed=8)), "a different seed must change the start"


def test_vector_env_steps_several_cells():
    envs = gym.make_vec("tmskills/Wiping-v0", num_envs=2, vectorization_mode="sync", surface="planar")
    obs, info = envs.reset(seed=[0, 1])
    assert obs.shape == (2, envs.single_observation_space.shape[0])
    obs, r, term, trunc, info = envs.step(np.zeros((2, 8)))
    assert obs.shape[0] == 2 and r.shape == (2,) and info["tank_energy"].shape == (2,)
    envs.close()


def test_steady_force_tracking_on_the_plane():
    """Holding on the plane at f_d = 5 N the pad presses 5 N +- 0.5 N in steady state."""
    env = WipingEnv(surface="planar", force_n=5.0)
    env.reset(seed=0)
    forces, contact = [], []
    for k in range(250):
        _, _, _, _, info = env.step(np.zeros(8))
        if k >= 150:
            forces.append(info["normal_force"])
            contact.append(info["contact"])
    assert all(contact)
    assert abs(np.mean(forces) - 5.0) < 0.5
    # The F/T wrench in the observation agrees with the force the tank's loop sees.
    obs = env._get_obs()
    assert obs[OBS_SLICES["wrench"]][2] == pytest.approx(forces[-1], abs=0.5)


def test_observation_reports_tank_and_valve():
    env = WipingEnv(surface="planar")
    obs, info = env.reset(seed=0, options={"tank_energy_j": 3.5})
    assert obs[OBS_SLICES["tank_energy"]][0] == 3.5 and obs[OBS_SLICES["valve"]][0] == 1.0
    assert info["tank_energy"] == 3.5


def test_the_action_space_and_its_docstring_table_follow_the_action_layout():
    # The table's rows name the layout's entries at their indices, with the space's bounds.
    env = WipingEnv(surface="planar")
    doc = WipingEnv.__doc__.split("## Action Space")[1].split("## Observation Space")[0]
    rows = [
        [c.strip() for c in line.strip().strip("|").split("|")]
        for line in doc.splitlines()
        if line.strip().startswith("| ") and "index" not in line
    ]
    assert [r[1] for r in rows] == [name for name, _ in ACTION_LAYOUT]
    for index, name, _, low, high, _ in rows:
        part = ACTION_SLICES[name]
        first, _, last = index.partition("-")
        assert (int(first), int(last or first)) == (part.start, part.stop - 1)
        assert np.all(env.action_space.low[part] == float(low))
        assert np.all(env.action_space.high[part] == float(high))


def test_the_injection_goes_into_the_tank_and_the_force_offset_onto_f_d():
    env = WipingEnv(surface="planar")
    env.reset(seed=0, options={"tank_energy_j": 0.0})
    action = np.zeros(env.action_space.shape)
    action[ACTION_INJECT], action[ACTION_FORCE] = 0.25, 2.0
    obs, _, _, _, info = env.step(action)
    assert info["energy_injected"] == 0.25
    assert obs[OBS_SLICES["desired_force"]][0] == env.default_force_n + 2.0


@pytest.mark.parametrize("compiled", [True, False])
def test_the_refused_energy_in_info_is_the_ceilings_count_step_by_step(compiled):
    """Below the tank's ceiling nothing is refused; above it each step's
    ``info["energy_refused"]`` is exactly what the controller's count grew by, they add up to
    that count, and the tank never holds more than the ceiling (compiled and Python steps)."""
    from tmskills.control import UficGains

    for ceiling, expect_refusal in ((0.1, True), (1000.0, False)):
        env = WipingEnv(surface="planar", tank_energy_j=0.02, gains=UficGains(tank_max_j=ceiling))
        env.reset(seed=0)
        ctl, total = env.controller, 0.0
        action = np.zeros(env.action_space.shape)
        action[ACTION_INJECT] = 0.03
        if not compiled:
            action[ACTION_SLICES["rotation_step"]] = 1e-4  # a rotation step runs in Python
        for _ in range(12):
            before = ctl.energy_refused_j
            _, _, _, _, info = env.step(action)
            assert info["energy_refused"] == ctl.energy_refused_j - before
            assert info["tank_energy"] <= ceiling
            total += info["energy_refused"]
        assert total == pytest.approx(ctl.energy_refused_j, rel=1e-12, abs=0.0)
        assert (ctl.energy_refused_j > 0.1) == expect_refusal and (total == 0.0) != expect_refusal
        assert (env._solo.steps > 0) == compiled
        _, info = env.reset(seed=0)
        assert info["energy_refused"] == 0.0 and ctl.energy_refused_j == 0.0


def test_injection_only_wrapper_executes_the_reference():
    env = InjectionOnly(WipingEnv(surface="planar"))
    assert env.action_space.shape == (1,)
    env.reset(seed=0, options={"tank_energy_j": 0.0})
    _, _, _, _, info = env.step(np.array([0.5]))
    assert info["energy_injected"] == 0.5


def test_numerical_instability_ends_the_episode_with_a_flag():
    """A blown-up state (here: a NaN velocity, as a diverging simulation produces) terminates
    the episode with info['unstable'] and a finite observation, instead of crashing."""
    env = WipingEnv(surface="planar")
    env.reset(seed=0)
    env.step(np.zeros(8))
    env.data.qvel[3] = np.nan
    obs, r, term, trunc, info = env.step(np.zeros(8))
    assert term and info["unstable"] and not trunc
    assert np.all(np.isfinite(obs))


def _run_until_fault(env, action, steps=300):
    for _ in range(steps):
        _, _, term, trunc, info = env.step(action)
        if term or trunc:
            return term, info
    return False, info


def test_a_wild_start_is_a_fault_not_a_silent_episode():
    """Joints thrown at hundreds of rad/s are a fault, not a normal step."""
    env = WipingEnv(surface="planar", reset_noise_scale=10.0)
    env.reset(seed=0)
    term, info = _run_until_fault(env, np.zeros(8), steps=20)
    assert term and info["unstable"] and info["fault"]


def test_pushing_the_pad_through_the_curved_surface_is_a_fault():
    """1 cm down per step with +20 N drove the pad 70 cm through the height field, unflagged.

    Now the episode ends on a fault (here the arm slides off the patch's edge and drops: a
    joint exceeds its velocity limit) while the pad is still near the surface's height.
    """
    env = WipingEnv(surface="curved")
    env.reset(seed=0)
    term, info = _run_until_fault(env, np.array([0, 0, -0.01, 0, 0, 0, 20.0, 0.0]), steps=1500)
    assert term and info["fault"]
    assert env.data.site_xpos[env.cell.tcp_site, 2] > 0.15, "stopped before it fell through"


def test_the_pad_deep_inside_a_surface_is_a_fault():
    env = WipingEnv(surface="planar")
    env.reset(seed=0)
    env.step(np.zeros(8))
    assert env._fault() is None
    env.data.site_xpos[env.cell.tcp_site, 2] -= 0.05  # as if the pad had sunk 5 cm into the box
    assert "inside the surface" in env._fault()


def test_the_compiled_fault_check_finds_the_exact_depth_on_a_curved_surface():
    """The compiled check's per-cell height bound never hides a pad deeper than the limit, and
    a pad above it is no fault: the curved panel's own heights decide, everywhere on the patch."""
    env = WipingEnv(surface="curved")
    env.reset(seed=0)
    env.step(np.zeros(8))
    s, rng = env.surface, np.random.default_rng(0)
    x = rng.uniform(-s.size_m[0] / 2, s.size_m[0] / 2, 400)
    y = rng.uniform(-s.size_m[1] / 2, s.size_m[1] / 2, 400)
    depth = rng.uniform(0.0, 0.06, 400)
    deep = []
    for xi, yi, di in zip(x, y, depth):
        local = np.array([xi, yi, float(s.height(np.float64(xi), np.float64(yi))) - di])
        env.data.site_xpos[env.cell.tcp_site] = s.local_to_world(local)
        deep.append("inside the surface" in (env._fault() or ""))
    assert deep == list(depth > 0.03)
    assert 100 < sum(deep) < 300


def _periods_both_ways(make, n_periods, slide_m):
    """advance_periods on one env, advance period by period on a twin: what each gives."""
    one, twin = make(), make()
    for env in (one, twin):
        env.reset(seed=3)
    n = one.substeps * n_periods
    ramp = np.linspace(0.0, slide_m, n)[:, None] * np.array([0.0, 1.0, 0.0])
    pos = np.repeat(one._ref_pos[:1], n, axis=0) + ramp
    quat = np.repeat(one._ref_quat[:1], n, axis=0)
    twist = np.zeros((n, 6))
    force = np.full(n, 6.0)
    stats, pads, fault = one.advance_periods(pos, quat, twist, force, n_periods)
    twin_stats, twin_pads, twin_fault = [], [], None
    for k in range(n_periods):
        sl = slice(k * twin.substeps, (k + 1) * twin.substeps)
        period, twin_fault = twin.advance(pos[sl], quat[sl], twist[sl], force[sl])
        twin_stats.append(period)
        twin_pads.append(twin.data.site_xpos[twin.cell.tcp_site].copy())
        if twin_fault is not None:
            break
    return (one, stats, pads, fault), (twin, twin_stats, np.array(twin_pads), twin_fault)


def test_periods_in_one_compiled_call_are_the_periods_one_by_one():
    """advance_periods is advance's physics to the bit (a noisy F/T sensor included): the same
    statistics, pad positions, state, observation and time; and it stops at the same fault."""
    (a, stats, pads, fault), (b, twin_stats, twin_pads, twin_fault) = _periods_both_ways(
        lambda: WipingEnv(surface="curved", ft_noise_n=0.3), 30, 0.03
    )
    assert fault is twin_fault is None and len(stats) == 30
    assert stats == twin_stats and any(s.in_contact for s in stats)
    np.testing.assert_array_equal(pads, twin_pads)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(a._get_obs(), b._get_obs())
    assert a._time_s() == b._time_s() and a.last_stats == b.last_stats

    (a, stats, _, fault), (b, twin_stats, _, twin_fault) = _periods_both_ways(
        lambda: WipingEnv(surface="planar", reset_noise_scale=10.0), 20, 0.0
    )
    assert fault is not None and fault == twin_fault and stats == twin_stats and len(stats) < 20
    with pytest.raises(ValueError, match="ref_pos must have shape"):
        a.advance_periods(np.zeros((5, 3)), np.zeros((10, 4)), np.zeros((10, 6)), np.zeros(10), 1)


def test_an_ordinary_hold_has_no_fault():
    env = WipingEnv(surface="curved")
    env.reset(seed=0)
    term, info = _run_until_fault(env, np.zeros(8), steps=150)
    assert not term and info["fault"] is None


def test_execute_skill_stops_at_max_episode_s():
    from tmskills.execute import execute_skill
    from tmskills.skills.planner import line_across_centre

    env = WipingEnv(surface="planar", max_episode_s=1.0)
    trace = execute_skill(env, line_across_centre("planar"))
    assert trace.steps == 101 and trace.fault is None


def test_bad_inputs_are_rejected_with_clear_errors():
    env = WipingEnv(surface="planar")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(8, np.nan))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"tank": 1})
    with pytest.raises(ValueError, match="unknown surface"):
        WipingEnv(surface="moon")
    with pytest.raises(ValueError, match="friction"):
        WipingEnv(friction=-1)


def test_tick_record_is_what_mujoco_holds_after_each_tick():
    """The last tick of each step equals what mjData holds after the step: touch sensor, pad
    height, and the pad-board contact, checked by scanning mjData.contact."""
    from tmskills.skills.planner import line_across_centre

    env = WipingEnv("planar_dropoff", 0.4, record_ticks=True)
    _, info = env.reset(options={"skill": line_across_centre("planar", 5.0, 0.05, 0.2)})
    assert env.last_ticks is None
    d, c = env.data, env.cell
    board = env.model.geom("board").id
    hits = []
    truncated = False
    while not truncated:
        _, _, _, truncated, info = env.step(np.zeros(8))
        ticks = env.last_ticks
        assert len(ticks) == env.substeps
        pairs = {tuple(sorted(g)) for g in d.contact.geom[: d.ncon]}
        hit = tuple(sorted((c.pad_geom, board))) in pairs
        assert ticks.on_board[-1] == hit
        assert ticks.touch_n[-1] == d.sensordata[c.touch_adr]
        assert ticks.tcp_z_m[-1] == d.site_xpos[c.tcp_site, 2]
        hits.append(hit)
    assert any(hits) and not all(hits), "the pad must fall off the edge onto the board"
    assert WipingEnv("planar").last_ticks is None  # recording is off by default


def test_tick_record_shows_when_the_valve_shut():
    env = WipingEnv("planar", 0.4, record_ticks=True)
    env.reset(seed=0, options={"tank_energy_j": 0.03})
    closed = []
    for _ in range(300):
        _, _, _, _, info = env.step(np.array([0, 0.0005, 0, 0, 0, 0, 0, 0.0]))
        closed.append(int((~env.last_ticks.valve_open).sum()))
        assert closed[-1] == info["valve_closed_steps"]
    assert 0 < sum(closed) < 300 * env.substeps


# ------------------------------------------------------------------ API
def test_registered_with_a_time_limit():
    assert gym.spec("tmskills/Wiping-v0").max_episode_steps == 3000


def test_step_before_reset_and_after_the_end_raise():
    from gymnasium.error import ResetNeeded

    env = WipingEnv(surface="planar", max_episode_s=0.05)
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(np.zeros(8))
    env.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, _ = env.step(np.zeros(8))
    assert trunc
    with pytest.raises(ResetNeeded, match="ended"):
        env.step(np.zeros(8))
    env.reset(seed=0)
    env.step(np.zeros(8))  # a new episode steps again


def test_a_failed_reset_leaves_the_env_as_it_was():
    """The issue's case: a skill and a negative tank used to install the skill, then raise;
    the next step jumped 10 cm. Now the episode goes on exactly like an untouched twin's."""
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar")
    env, twin = WipingEnv(surface="planar"), WipingEnv(surface="planar")
    for e in (env, twin):
        e.reset(seed=0)
        e.step(np.zeros(8))
    with pytest.raises(ValueError, match="tank_energy_j"):
        env.reset(seed=5, options={"skill": skill, "tank_energy_j": -1})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=5, options={"skil": skill})
    assert env.skill is None
    a, b = env.step(np.zeros(8)), twin.step(np.zeros(8))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert env.np_random.random() == twin.np_random.random(), "the generator was not reseeded"


def test_a_numpy_integer_seed_with_a_new_skill_starts_that_episode():
    """The issue's case: ``reset(seed=np.int64(3), options={"skill": other})`` put the skill in,
    then Gymnasium refused the numpy seed, and the next plain reset ran the failed call's skill.
    The seed is converted before anything changes: the same episode as ``seed=3``."""
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar")
    env, twin = WipingEnv(surface="planar"), WipingEnv(surface="planar")
    env.reset(seed=0)
    obs, _ = env.reset(seed=np.int64(3), options={"skill": skill})
    ref, _ = twin.reset(seed=3, options={"skill": skill})
    assert np.array_equal(obs, ref) and env.skill is skill
    assert np.array_equal(env.step(np.zeros(8))[0], twin.step(np.zeros(8))[0])
    for bad in (3.0, -1, np.int64(-2), True, "3"):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=bad, options={"skill": None})
    assert env.skill is skill, "a refused seed changed the skill"


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"max_episode_s": float("nan")}, "max_episode_s"),
        ({"max_episode_s": 0}, "max_episode_s"),
        ({"max_episode_s": -1}, "max_episode_s"),
        ({"force_n": -1}, "force_n"),
        ({"force_n": 1e6}, "force_n"),
        ({"reset_noise_scale": -0.1}, "reset_noise_scale"),
        ({"width": 0}, "width"),
        ({"height": -2}, "height"),
        ({"width": 2.5}, "width"),
        ({"friction": "0.4"}, "friction"),
        ({"friction": [0.4]}, "friction"),
        ({"friction": True}, "friction"),
        ({"tank_energy_j": float("inf")}, "tank_energy_j"),
        ({"control_period_s": float("nan")}, "control_period_s"),
        ({"gains": {}}, "gains"),
    ],
)
def test_constructor_arguments_are_validated_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        WipingEnv(**kwargs)


def test_pickles_after_render_and_the_copy_continues():
    import pickle

    env = WipingEnv(surface="planar", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(8))
    assert env.render().shape == (240, 320, 3)
    copy = pickle.loads(pickle.dumps(env))
    a, b = env.step(np.zeros(8)), copy.step(np.zeros(8))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert copy.render().shape == (240, 320, 3)


def test_wrappers_rebuild_from_their_spec_and_pass_check_env():
    from tmskills.expert import expert_power_w
    from tmskills.morph import ScheduledTank
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar", 5.0, 0.05, 0.12)
    for env in (
        InjectionOnly(gym.make("tmskills/Wiping-v0")),
        ScheduledTank(gym.make("tmskills/Wiping-v0"), lambda s: expert_power_w(s, 0.4), skill=skill),
    ):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # physical units, unbounded observations: low level
            check_env(env)
        rebuilt = gym.make(env.spec)
        rebuilt.reset(seed=0)
        rebuilt.step(np.zeros(rebuilt.action_space.shape))
        assert type(rebuilt) is type(env)


def test_stable_baselines3_check_env_passes_on_the_simulator_and_its_wrappers():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    from tmskills.expert import expert_power_w
    from tmskills.morph import ScheduledTank
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar", 5.0, 0.05, 0.12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the low-level action space is physical: SB3 says so
        for env in (
            WipingEnv("planar"),
            InjectionOnly(WipingEnv("planar")),
            ScheduledTank(WipingEnv("planar"), lambda s: expert_power_w(s, 0.4), skill=skill),
        ):
            sb3_checker.check_env(env)


def test_advance_runs_one_period_on_an_explicit_reference():
    """advance() with the reference step() would build gives step()'s physics bit for bit."""
    a, b = WipingEnv(surface="planar"), WipingEnv(surface="planar")
    a.reset(seed=0)
    b.reset(seed=0)
    for _ in range(20):
        pos, quat, twist, f_d = b._reference_slice(np.zeros(8))
        stats, fault = b.advance(pos, quat, twist, np.full(b.substeps, f_d))
        _, _, _, _, info = a.step(np.zeros(8))
        assert fault is None and stats.energy_drawn_j == info["energy_drawn"]
    assert np.array_equal(a.data.qpos, b.data.qpos)
    with pytest.raises(ValueError, match="ref_pos"):
        b.advance(pos[:3], quat, twist, np.full(b.substeps, f_d))


def test_a_placed_surface_moves_the_contact_and_the_ground_truth_with_it():
    """place_surface shifts the surface along its normal (and tilts it): the held pad presses
    on it where it now is, with the same force, and place_surface() puts it back."""
    env = WipingEnv(surface="planar")

    def held():
        env.reset(seed=0)
        for _ in range(100):
            obs, _, _, _, info = env.step(np.zeros(8))
        return obs[OBS_SLICES["tcp_pos"]][2], info["normal_force"]

    z0, f0 = held()
    body = env.model.body("surface").id
    registered = env.model.body_pos[body].copy()
    env.place_surface(shift_m=0.004)
    z1, f1 = held()
    assert z1 - z0 == pytest.approx(0.004, abs=3e-4) and f1 == pytest.approx(f0, abs=0.3)
    assert env.surface.center_m[2] == pytest.approx(registered[2] + 0.004)
    env.place_surface(tilt_rad=np.deg2rad(3.0))
    _, f2 = held()
    assert f2 == pytest.approx(f0, abs=0.3) and env.surface.tilt_rad == pytest.approx(np.deg2rad(3.0))
    env.place_surface()
    assert np.array_equal(env.model.body_pos[body], registered) and held()[0] == pytest.approx(z0, abs=1e-9)
    with pytest.raises(ValueError, match="shift_m"):
        env.place_surface(shift_m=np.nan)


def test_a_skill_seen_before_resets_as_a_fresh_one_and_a_changed_one_is_checked_again():
    """A reset keeps the checked skill's resampled reference for its next reset: an episode of
    it is bit for bit a fresh env's; a skill changed in place after a reset (a sample moved out
    of reach, a zero's sign flipped) is checked and resampled again, as on its first reset."""
    from tmskills.skill import SkillError
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar")
    env = WipingEnv(surface="planar")

    def episode(e, seed):
        obs = [e.reset(seed=seed, options={"skill": skill})[0]]
        return obs + [e.step(np.zeros(8))[0] for _ in range(5)]

    first = episode(env, 1)
    assert id(skill) in env._prepared
    again, fresh = episode(env, 1), episode(WipingEnv(surface="planar"), 1)
    for a, b, c in zip(first, again, fresh):
        assert a.tobytes() == b.tobytes() == c.tobytes()
    rows = env._ref_pos
    flat = skill.twist.reshape(-1)  # a view
    k = int(np.flatnonzero(flat == 0.0)[0])
    flat[k] = -flat[k]  # 0.0 becomes -0.0: equal, but not the same bits
    env.reset(seed=1, options={"skill": skill})
    assert env._ref_pos is not rows, "a changed sign of zero is a changed skill"
    skill.position_m[7] += 5.0  # a jump of 5 m
    with pytest.raises(SkillError, match="sample 7: position jumps"):
        env.reset(seed=1, options={"skill": skill})
