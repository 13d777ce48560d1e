"""The learning tasks (tmskills.tasks): API conformance, seeding, reward terms, physics of the task."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import tmskills  # noqa: F401  (registers the environments)
from tmskills.cell.surfaces import get_surface
from tmskills.errors import UserError
from tmskills.expert import expert_energy_j, expert_power_w
from tmskills.tasks import TankScheduleEnv, WipeDirtEnv
from tmskills.tasks import wipe_dirt as wd
from tmskills.tasks.policies import (
    BudgetPolicy,
    ConstantPolicy,
    RandomPolicy,
    SchedulePolicy,
    ZigzagPolicy,
    run_episode,
)

TASKS = ["tmskills/WipeDirt-v1", "tmskills/TankSchedule-v1"]


def _small_tank(**kw):
    return TankScheduleEnv(n_skills=8, **kw)


def _dropoff_index(env: TankScheduleEnv) -> int:
    return next(i for i in range(env.n_skills) if env.entry(i).dropoff)


def _plain_index(env: TankScheduleEnv) -> int:
    return next(i for i in range(env.n_skills) if not env.entry(i).dropoff and env.entry(i).surface != "curved")


@pytest.mark.parametrize("env_id", TASKS)
def test_registered_with_a_time_limit_and_normalised_float32_actions(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps is not None
    space = env.action_space
    assert space.dtype == np.float32 and np.all(space.low == -1) and np.all(space.high == 1)
    assert env.observation_space.dtype == np.float32
    env.close()


@pytest.mark.parametrize("env_id", TASKS)
def test_gymnasium_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    assert not [str(w.message) for w in caught]
    env.close()


@pytest.mark.parametrize("env_id", TASKS)
def test_stable_baselines3_check_env_passes_without_warnings(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env.unwrapped, warn=True)
    assert not [str(w.message) for w in caught]


def test_the_registered_time_limit_alone_ends_a_dirt_episode():
    env = gym.make("tmskills/WipeDirt-v1")
    assert env.spec.max_episode_steps == 150 and env.unwrapped.max_steps is None


def _steps_until_the_end(env, action):
    env.reset(seed=0)
    k = 0
    while True:
        k += 1
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return k, obs, terminated, truncated


def test_max_episode_steps_given_to_gym_make_governs_the_dirt_episode():
    """Longer than the registered 150 steps: the episode runs to it (the time observation
    counts on), truncated there; shorter: it is cut there."""
    hold = np.zeros(3, np.float32)  # holds the pad at 8 N: never a success, never a fault
    for limit in (160, 12):
        env = gym.make("tmskills/WipeDirt-v1", max_episode_steps=limit)
        k, obs, terminated, truncated = _steps_until_the_end(env, hold)
        assert (k, terminated, truncated) == (limit, False, True)
        assert obs[wd.OBS_SLICES["time"]][0] == pytest.approx(limit * 0.1 / 15.0)


def test_the_dirt_tasks_episode_s_ends_its_episodes_when_made_directly():
    k, _, terminated, truncated = _steps_until_the_end(WipeDirtEnv(episode_s=0.5), np.zeros(3, np.float32))
    assert (k, terminated, truncated) == (5, False, True)


def test_the_v0_ids_are_refused_naming_v1():
    for name in ("WipeDirt", "TankSchedule"):
        with pytest.raises(gym.error.DeprecatedEnv, match=f"tmskills/{name}-v1"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gym.make(f"tmskills/{name}-v0")


def test_every_tank_episode_fits_the_registered_limit():
    env = _small_tank()
    limit = gym.spec("tmskills/TankSchedule-v1").max_episode_steps
    # The longest skill: the 0.6 s approach, the longest wipe with its 0.5 s slow-down, the hold.
    assert (0.6 + env.wipe_range_s[1] + 0.5 + env.hold_s) / 0.01 < limit
    assert all(len(env.entry(i).skill) <= limit for i in range(env.n_skills))


def _episode_key(env, seed):
    obs, info = env.reset(seed=seed)
    if isinstance(env.unwrapped, WipeDirtEnv):
        return np.concatenate([obs, env.unwrapped.dirt.ravel()])
    return np.append(obs, env.unwrapped.episode.index)


@pytest.mark.parametrize("env_id", TASKS)
def test_reset_seed_draws_the_episode(env_id):
    env = gym.make(env_id)
    a, b = _episode_key(env, 3), _episode_key(env, 3)
    assert np.array_equal(a, b), "the same seed must give the same episode"
    assert not all(np.array_equal(a, _episode_key(env, s)) for s in (4, 5, 6)), "other seeds must give other episodes"


@pytest.mark.parametrize("env_id", TASKS)
def test_reward_is_the_sum_of_its_terms_in_info(env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    terms = [k for k in info if k.startswith("reward_")]
    assert len(terms) >= 4
    for _ in range(40):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert reward == pytest.approx(sum(info[k] for k in terms), abs=1e-12)
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            break


@pytest.mark.parametrize("env_id", TASKS)
def test_stepping_outside_an_episode_raises(env_id):
    # The dirt task ends its own episodes only when given episode_s (else gym.make's TimeLimit does).
    env = WipeDirtEnv(episode_s=1.0) if "WipeDirt" in env_id else gym.make(env_id).unwrapped
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(env.action_space.shape, np.float32))
    env.reset(seed=0)
    while True:
        _, _, terminated, truncated, _ = env.step(np.ones(env.action_space.shape, np.float32))
        if terminated or truncated:
            break
    with pytest.raises(ResetNeeded, match="ended"):
        env.step(np.zeros(env.action_space.shape, np.float32))


@pytest.mark.parametrize("env_id", TASKS)
def test_pickles_after_render(env_id):
    env = gym.make(env_id, render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, np.float32))
    assert env.render().shape == (240, 320, 3)
    copy = pickle.loads(pickle.dumps(env))
    a = env.step(np.zeros(env.action_space.shape, np.float32))
    b = copy.step(np.zeros(env.action_space.shape, np.float32))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1], "the copy continues the same episode"


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"episode_s": float("nan")}, "episode_s"),
        ({"episode_s": 0}, "episode_s"),
        ({"region_m": 0.13}, "region_m"),
        ({"speed_max_m_s": -0.1}, "speed_max_m_s"),
        ({"force_range_n": (5, 1)}, "force_range_n"),
        ({"clean_band_n": (3, 1e6)}, "clean_band_n"),
        ({"patches": (3, 1)}, "patches"),
        ({"energy_weight": -1}, "energy_weight"),
        ({"friction": "0.4"}, "friction"),
        ({"policy_period_s": 0.015}, "policy_period_s"),
        ({"width": 0}, "width"),
        ({"surface": "planar_dropoff"}, "planar_dropoff"),
    ],
)
def test_dirt_task_rejects_bad_arguments_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        WipeDirtEnv(**kwargs)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"surfaces": ()}, "surfaces"),
        ({"surfaces": ("planar_dropoff",)}, "drop-off"),
        ({"dropoff_prob": 1.5}, "dropoff_prob"),
        ({"n_skills": 0}, "n_skills"),
        ({"max_inject_j": 0}, "max_inject_j"),
        ({"hold_s": -1}, "hold_s"),
        ({"speed_range_m_s": (0.05, 0.5)}, "speed_range_m_s"),
        ({"energy_weight": float("inf")}, "energy_weight"),
    ],
)
def test_tank_task_rejects_bad_arguments_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        TankScheduleEnv(**kwargs)


def test_a_failed_reset_leaves_the_task_as_it_was():
    env, twin = WipeDirtEnv(), WipeDirtEnv()
    for e in (env, twin):
        e.reset(seed=1)
        e.step(np.array([0.5, 0.5, 0.0], np.float32))
    with pytest.raises(ValueError, match="dirt"):
        env.reset(seed=2, options={"dirt": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="start_xy"):
        env.reset(seed=2, options={"start_xy": (1.0, 0.0)})
    a, b = (e.step(np.array([0.5, -0.5, 0.2], np.float32)) for e in (env, twin))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    tank = _small_tank()
    tank.reset(seed=0)
    with pytest.raises(ValueError, match="tank_energy_j"):
        tank.reset(seed=1, options={"tank_energy_j": -1.0})
    with pytest.raises(ValueError, match="skill_index"):
        tank.reset(seed=1, options={"skill_index": 99})
    tank.step(np.zeros(1, np.float32))  # the episode goes on


# ------------------------------------------------------------------ the dirt task's physics
def _pressing(force_n: float, steps: int = 8):
    """Hold still on a fully dirty square, commanding ``force_n``; the final info."""
    env = WipeDirtEnv()
    full = np.ones((env.n_cells, env.n_cells), bool)
    env.reset(seed=0, options={"dirt": full, "start_xy": (0.0, 0.0)})
    a = np.array([0.0, 0.0, 2 * (force_n - 1.0) / 14.0 - 1.0], np.float32)
    total = {}
    for _ in range(steps):
        _, _, _, _, info = env.step(a)
        for k in ("reward_clean", "reward_force"):
            total[k] = total.get(k, 0.0) + info[k]
    return env, info, total


def test_pressing_within_the_band_cleans_the_cells_under_the_pad():
    """The Ø 40 mm pad at rest presses 5 N: it cleans the cells whose centres lie within 20 mm
    of its centre (12 of the 1 cm cells around the square's centre), and nothing else."""
    env, info, total = _pressing(5.0, steps=15)
    assert info["contact"] == 1.0 and abs(info["normal_force"] - 5.0) < 0.5
    cleaned = ~env.dirt
    x, y = env.pad_xy()
    dist = np.hypot(env._cx - x, env._cy - y)
    assert cleaned[dist < wd.PAD_RADIUS_M - 0.002].all()
    assert not cleaned[dist > wd.PAD_RADIUS_M + 0.002].any()
    assert info["newly_cleaned_cm2"] == 0 and info["cleaned_cm2"] == cleaned.sum()
    assert total["reward_clean"] == pytest.approx(100 * cleaned.sum() / cleaned.size)
    assert total["reward_force"] == 0.0


def _press_then_slide(force_n: float):
    """Press ``force_n`` on a clean spot for 1 s, then slide 8 cm over dirt (x > 3 cm)."""
    env = WipeDirtEnv()
    dirt = env._cx > 0.03
    env.reset(seed=0, options={"dirt": dirt, "start_xy": (-0.05, 0.0)})
    f = np.float32(2 * (force_n - 1.0) / 14.0 - 1.0)
    total = {"reward_clean": 0.0, "reward_force": 0.0}
    forces = []
    for k in range(20):
        _, _, _, _, info = env.step(np.array([0.0 if k < 10 else 1.0, 0.0, f], np.float32))
        total = {t: total[t] + info[t] for t in total}
        forces.append(info["normal_force"])
    return env, forces, total


def test_the_energy_term_charges_energy_paid_and_never_rewards_a_refund():
    """Random commands make some control periods return energy to the tank (the net of the
    step is then negative): the term charges only what the periods paid, never pays out."""
    env = gym.make("tmskills/WipeDirt-v1")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    refunds = 0
    for _ in range(60):
        *_, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        assert info["reward_energy"] == pytest.approx(-2.0 * info["energy_paid"])
        assert info["reward_energy"] <= 0
        assert info["energy_paid"] >= max(info["energy_drawn"], 0.0)
        refunds += info["energy_drawn"] < 0
    assert refunds > 0, "no step returned energy: the test would check nothing"


def test_pressing_beyond_the_band_cleans_nothing_and_is_penalised():
    """Sliding over the dirt at 15 N (above the 10 N band) cleans nothing and pays the
    excess-force term; the same slide at 5 N cleans."""
    env, forces, total = _press_then_slide(15.0)
    assert min(forces[5:]) > 12.0
    assert total["reward_clean"] == 0.0 and total["reward_force"] < -1.0
    env, forces, total = _press_then_slide(5.0)
    assert total["reward_clean"] > 3.0 and total["reward_force"] == 0.0


def test_the_target_never_leaves_the_dirty_square():
    env = WipeDirtEnv()
    env.reset(seed=0, options={"start_xy": (0.08, 0.08)})
    for _ in range(20):
        obs, *_ = env.step(np.array([1.0, 1.0, 0.0], np.float32))
    assert np.all(np.abs(obs[wd.OBS_SLICES["target_xy"]]) <= 1.0)
    assert np.allclose(obs[wd.OBS_SLICES["target_xy"]], 1.0)
    assert np.allclose(env.pad_xy(), env.region_m / 2, atol=0.005)


def test_the_scripted_zigzag_cleans_the_square():
    env = gym.make("tmskills/WipeDirt-v1")
    result = run_episode(env, ZigzagPolicy(), seed=0)
    assert result["last_info"]["cleaned_fraction"] >= 0.9
    zero = run_episode(env, ConstantPolicy.zero(env.action_space), seed=0)
    rand = run_episode(env, RandomPolicy(env.action_space, 0), seed=0)
    assert result["last_info"]["cleaned_cm2"] > 2 * max(
        zero["last_info"]["cleaned_cm2"], rand["last_info"]["cleaned_cm2"]
    )


# ------------------------------------------------------------------ the tank task's physics
def test_a_dry_tank_starves_the_controller():
    """Injecting nothing into a 1 mJ tank shuts the valve: the pad barely tracks f_d."""
    env = _small_tank()
    result = run_episode(env, BudgetPolicy("none", 1e-3), seed=0)
    assert result["terms"]["reward_track"] < 30 and not result["last_info"]["is_success"]


def test_the_scripted_budgets_use_the_episodes_drawn_friction():
    """On a task with randomised friction the expert budget is the estimate at the friction the
    episode drew (the tank the env starts with), not at the constructor's nominal one."""
    env = TankScheduleEnv(surfaces=("planar",), n_skills=2, friction_range=(0.3, 0.5))
    policy = BudgetPolicy("expert", "expert")
    frictions = []
    for seed in range(3):
        obs, info = env.reset(seed=seed, options=policy.reset_options)
        policy.reset(env, obs, info)
        frictions.append(info["friction"])
        assert policy.budget.tank_initial_j == pytest.approx(info["tank_energy"], rel=1e-12)
        assert policy.budget.tank_initial_j == pytest.approx(expert_energy_j(env.skill, info["friction"]))
    assert len(set(frictions)) == 3 and 0.4 not in frictions


def test_an_ample_budget_falls_onto_the_board_after_the_drop_off():
    """200 J in the tank: past the edge the force loop drives the pad 12 cm down onto the
    board; the episode ends there with the board penalty, and the held energy costs."""
    env = _small_tank()
    i = _dropoff_index(env)
    obs, info = env.reset(options={"skill_index": i, "tank_energy_j": 200.0})
    while True:
        obs, reward, terminated, truncated, info = env.step(np.array([-1.0], np.float32))
        if terminated or truncated:
            break
    assert terminated and info["hit_board"] and info["reward_board"] == -100.0
    assert not info["is_success"] and info["held_energy_mean"] > 150


def test_a_schedule_completes_the_skill_and_holds_millijoules():
    """The tactile-morph schedule (here from 3x the expert's power, a stand-in for the TCN)
    completes a wipe and, on the drop-off, starves the fall: no hit."""
    env = _small_tank()
    policy = SchedulePolicy(lambda s: 3 * expert_power_w(s, 0.4))
    for i in (_plain_index(env), _dropoff_index(env)):
        policy.reset_options = {"skill_index": i}
        result = run_episode(env, policy, seed=0)
        info = result["last_info"]
        assert info["is_success"] and not info["hit_board"]
        assert info["held_energy_mean"] < 0.02


def test_the_injection_is_the_documented_map_of_the_action():
    env = _small_tank()
    env.reset(seed=0)
    for a, expected in ((-1.0, 0.0), (-0.3, 0.0), (0.5, 0.05 * 0.5**3), (1.0, 0.05), (3.0, 0.05)):
        _, _, _, _, info = env.step(np.array([a], np.float32))
        assert info["energy_injected"] == pytest.approx(expected)
        assert env.action_for(expected) == pytest.approx(float(np.clip(a, 0.0, 1.0)))


def test_the_centre_of_the_action_box_injects_nothing():
    """The zero action (a fresh Gaussian policy's mode) leaves the tank alone: on a drop-off
    skill the pad does not feed a fall onto the board, and action_for(0) is the centre."""
    env = _small_tank()
    env.reset(options={"skill_index": _dropoff_index(env)})
    injected = 0.0
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        injected += info["energy_injected"]
        if terminated or truncated:
            break
    assert injected == 0.0 and not info["hit_board"] and env.action_for(0.0) == 0.0


def test_the_end_of_the_skill_terminates_the_tank_episode_and_a_time_limit_truncates_it():
    """The task is over when the skill and its hold have run: terminated (nothing to
    bootstrap), not truncated; a TimeLimit shorter than the skill truncates."""
    env = gym.make("tmskills/TankSchedule-v1", n_skills=8)
    policy = SchedulePolicy(lambda s: 3 * expert_power_w(s, 0.4))
    policy.reset_options = {"skill_index": _plain_index(env.unwrapped)}
    result = run_episode(env, policy, seed=0)
    assert result["last_info"]["is_success"]
    assert (result["terminated"], result["truncated"]) == (True, False)
    assert result["steps"] == len(env.unwrapped.skill) - 1
    short = gym.make("tmskills/TankSchedule-v1", n_skills=8, max_episode_steps=20)
    k, _, terminated, truncated = _steps_until_the_end(short, np.full(1, 0.5, np.float32))
    assert (k, terminated, truncated) == (20, False, True)


def test_vector_env_steps_both_tasks():
    for env_id in TASKS:
        envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync")
        obs, _ = envs.reset(seed=[0, 1])
        obs, r, term, trunc, info = envs.step(np.zeros((2,) + envs.single_action_space.shape, np.float32))
        assert obs.shape == (2,) + envs.single_observation_space.shape and r.shape == (2,)
        envs.close()


# ------------------------------------------------------------------ randomisation
def test_randomisation_draws_each_episode_from_the_seed_after_the_dirt_and_start():
    """Friction, F/T noise and clean band drawn per episode from reset(seed), within their
    ranges; the dirt and start are drawn first, so the same seed gives the same ones as
    without randomisation (the default draws nothing more)."""
    plain = WipeDirtEnv()
    env = WipeDirtEnv(friction_range=(0.2, 0.8), ft_noise_range_n=(0.0, 0.5), clean_band_jitter_n=1.0)
    _, info0 = plain.reset(seed=4)
    assert (info0["friction"], info0["ft_noise_n"], info0["clean_band_n"]) == (0.4, 0.0, (3.0, 10.0))
    draws = []
    for seed in (4, 4, 5):
        obs, info = env.reset(seed=seed)
        draws.append((info["friction"], info["ft_noise_n"], info["clean_band_n"]))
        assert 0.2 <= info["friction"] <= 0.8 and 0.0 <= info["ft_noise_n"] <= 0.5
        assert all(abs(b - b0) <= 1.0 for b, b0 in zip(info["clean_band_n"], (3.0, 10.0)))
        assert np.all(env.sim.model.geom_friction[env._friction_geoms, 0] == info["friction"])
    assert draws[0] == draws[1] and draws[0] != draws[2]
    env.reset(seed=4)
    assert np.array_equal(env.dirt, plain.dirt) and np.array_equal(env.pad_xy(), plain.pad_xy())


def test_the_tank_task_draws_friction_and_ft_noise_per_episode_after_the_skill():
    """The same options on TankSchedule: drawn from reset(seed) after the skill (the same
    skills as without randomisation), within their ranges, into the episode's simulator; the
    expert budget is the expert estimate at the drawn friction."""
    from tmskills.expert import expert_energy_j

    plain = _small_tank()
    env = _small_tank(friction_range=(0.2, 0.8), ft_noise_range_n=(0.0, 0.5))
    _, info0 = plain.reset(seed=3)
    assert (info0["friction"], info0["ft_noise_n"]) == (0.4, 0.0)
    draws = []
    for seed in (3, 3, 6):
        _, info = env.reset(seed=seed, options={"tank_energy_j": "expert"})
        draws.append((info["friction"], info["ft_noise_n"]))
        assert 0.2 <= info["friction"] <= 0.8 and 0.0 <= info["ft_noise_n"] <= 0.5
        geoms = env._friction_geoms[info["surface"]]
        assert np.all(env.sim.model.geom_friction[geoms, 0] == info["friction"])
        assert info["tank_energy"] == pytest.approx(expert_energy_j(env.skill, info["friction"]))
    assert draws[0] == draws[1] and draws[0] != draws[2]
    _, info = env.reset(seed=3)
    assert info["skill_index"] == info0["skill_index"]


@pytest.mark.parametrize("friction", [0.4, 1.0])
def test_randomised_friction_changes_pad_and_surface_only(friction):
    """The issue's case: with ``friction=1.0`` (MuJoCo's default, the robot links' value) the
    geoms chosen by friction value included the arm's links. Chosen by identity, the drawn
    friction reaches the pad and the surface (a drop-off's board too) and nothing else."""
    for env, sim in (
        (WipeDirtEnv(friction=friction, friction_range=(0.2, 0.3)), None),
        (_small_tank(friction=friction, friction_range=(0.2, 0.3)), "planar_dropoff"),
    ):
        sim = env.sim if sim is None else env._sim(sim)
        before = sim.model.geom_friction[:, 0].copy()
        geoms = env._friction_geoms if isinstance(env, WipeDirtEnv) else env._friction_geoms["planar_dropoff"]
        names = sorted(sim.model.geom(int(i)).name for i in geoms)
        assert names == (["pad", "surface"] if isinstance(env, WipeDirtEnv) else ["board", "pad", "surface"])
        sim.model.geom_friction[geoms, 0] = 0.25
        changed = np.flatnonzero(sim.model.geom_friction[:, 0] != before)
        assert set(changed) == set(geoms)


def test_a_wipe_range_beyond_the_registered_limit_warns_on_construction():
    """The issue's case: ``wipe_range_s=(10, 20)`` draws skills up to ~20 s that the registered
    700-step TimeLimit cut at 7 s without a word; the construction now says so (the default
    range fits, and is silent)."""
    with pytest.warns(UserWarning, match="max_episode_steps=2210"):
        _small_tank(wipe_range_s=(10, 20))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _small_tank()


def test_a_drawn_friction_is_the_friction_the_pad_works_against():
    """The same 3 s of zigzag at 5 N and <= 0.1 m/s on μ ≈ 0.1 and μ ≈ 0.8: sliding friction
    costs Δμ f v t <= 1.05 J more on the rougher one (damping, the rest, is the same)."""
    paid = []
    for mu in (0.1, 0.8):
        env = WipeDirtEnv(friction_range=(mu, mu + 1e-6), episode_s=3.0)
        paid.append(run_episode(env, ZigzagPolicy(), seed=0)["last_info"]["energy_total"])
    assert 0.5 < paid[1] - paid[0] < 1.1


def test_surface_pose_and_latency_are_drawn_per_episode_and_act():
    """Surface shift/tilt and latency drawn from reset(seed) within their ranges into the
    simulator; an action acts `latency_steps` steps late (nothing is injected before it)."""
    env = _small_tank(
        surface_shift_range_m=(-0.003, 0.003), surface_tilt_range_deg=(-2.0, 2.0), latency_range_steps=(0, 3)
    )
    draws = []
    for seed in (3, 3, 6):
        _, info = env.reset(seed=seed)
        draws.append((info["surface_shift_m"], info["surface_tilt_deg"], info["latency_steps"]))
        assert abs(info["surface_shift_m"]) <= 0.003 and abs(info["surface_tilt_deg"]) <= 2.0
        assert info["latency_steps"] in (0, 1, 2, 3)
        registered = get_surface(env.episode.surface)
        placed = env.sim.surface
        normal = registered.rotation[:, 2]
        assert np.dot(np.subtract(placed.center_m, registered.center_m), normal) == pytest.approx(
            info["surface_shift_m"], abs=1e-12
        )
        assert np.rad2deg(placed.tilt_rad - registered.tilt_rad) == pytest.approx(info["surface_tilt_deg"])
    assert draws[0] == draws[1] and draws[0] != draws[2]
    late = _small_tank(latency_range_steps=(2, 2))
    late.reset(seed=0)
    injected = [late.step(np.ones(1, dtype=np.float32))[4]["energy_injected"] for _ in range(3)]
    assert injected[:2] == [0.0, 0.0] and injected[2] == pytest.approx(late.max_inject_j)
    dirt = WipeDirtEnv(latency_range_steps=(1, 1), surface_shift_range_m=(0.002, 0.0021))
    _, info = dirt.reset(seed=0)
    assert info["latency_steps"] == 1 and 0.002 <= info["surface_shift_m"] <= 0.0021
    plain = WipeDirtEnv()
    plain.reset(seed=0)
    assert np.array_equal(dirt.dirt, plain.dirt)  # drawn after the dirt and the start
    for bad in (
        {"latency_range_steps": (0.5, 2)},
        {"latency_range_steps": (3, 1)},
        {"surface_shift_range_m": (0.0, 0.5)},
        {"surface_tilt_range_deg": (-10, 10)},
    ):
        with pytest.raises(UserError, match=next(iter(bad))):
            _small_tank(**bad)


@pytest.mark.parametrize("task", ["tank", "dirt"])
def test_the_tasks_info_carries_the_tanks_refused_energy(task):
    """Each task step's ``info["energy_refused"]`` is what the simulator's tank ceiling refused
    in it: 0 while the tank stays below the ceiling, and with the ceiling set just above the
    start the steps' values add up to the controller's count."""
    from tmskills.control import ufic

    env = _small_tank() if task == "tank" else WipeDirtEnv()
    _, info = env.reset(seed=0)
    assert info["energy_refused"] == 0.0
    ctl = env.sim.controller
    ctl.params[ufic.P_EMAX] = ctl.tank_energy_j + 0.01  # a low ceiling from this step on
    action = np.ones(1, np.float32) if task == "tank" else np.array([0.5, 0.0, 0.0], np.float32)
    total = 0.0
    for _ in range(20):
        before = ctl.energy_refused_j
        _, _, terminated, truncated, info = env.step(action)
        assert info["energy_refused"] == ctl.energy_refused_j - before >= 0.0
        total += info["energy_refused"]
        if terminated or truncated:
            break
    assert total == pytest.approx(ctl.energy_refused_j, rel=1e-12, abs=0.0)
    if task == "tank":  # 0.05 J a step into a tank 10 mJ below its ceiling
        assert total > 0.5


def _numpy_obs(env: WipeDirtEnv) -> np.ndarray:
    """WipeDirtEnv's observation as numpy computed it before it was compiled (dirt_step.observe)."""
    half = env.region_m / 2
    x, y = env._pad_local()
    f, blocks = np.zeros(5), np.zeros((wd.MAP_CELLS, wd.MAP_CELLS))
    wd.dirt_grid.summarise(env._dirt, env._cx, env._cy, x, y, env.n_cells // wd.MAP_CELLS, f, blocks)
    v, r = env.sim.controller.twist, env._rotation
    vx = (v[0] * r[0, 0] + v[1] * r[1, 0]) + v[2] * r[2, 0]
    vy = (v[0] * r[0, 1] + v[1] * r[1, 1]) + v[2] * r[2, 1]
    vmax = env.speed_max_m_s
    head = [
        x / half, y / half, vx / vmax, vy / vmax, env._target[0] / half, env._target[1] / half,
        env._velocity[0] / vmax, env._velocity[1] / vmax, env._last["normal_force"] / wd.FORCE_SCALE_N,
        env._force_cmd / wd.FORCE_SCALE_N, env._last["contact"],
        env.sim.controller.tank_energy_j / max(env.tank_energy_j, 1e-9),
        env._steps * env.policy_period_s / wd.EPISODE_S, 1.0 - env._dirt.sum() / env._dirt_total,
        f[0], f[1], f[2] / half, f[3] / half, f[4] / half,
    ]  # fmt: skip
    obs = np.concatenate((np.array(head, dtype=np.float32), blocks.ravel().astype(np.float32)))
    obs[np.isnan(obs)] = 0.0
    return np.minimum(np.maximum(obs, wd.OBS_LOW), wd.OBS_HIGH)


@pytest.mark.parametrize("surface", ["planar", "inclined"])
def test_the_compiled_glide_and_observation_give_the_numpy_bits(surface):
    """A flat surface's reference (dirt_step.glide_flat) and every observation
    (dirt_step.observe) are numpy's to the bit, full-speed commands into the walls included."""
    compiled, numpy_ = WipeDirtEnv(surface=surface, episode_s=6.0), WipeDirtEnv(surface=surface, episode_s=6.0)
    numpy_._reference = numpy_._glide_numpy  # the numpy glide, which the curved panel takes
    rng = np.random.default_rng(3)
    obs_c, _ = compiled.reset(seed=4)
    obs_n, _ = numpy_.reset(seed=4)
    walls = 0
    for t in range(60):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        if t % 5 == 0:
            a[:2] = np.sign(a[:2])
        step_c, step_n = compiled.step(a), numpy_.step(a)
        np.testing.assert_array_equal(step_c[0], step_n[0])
        np.testing.assert_array_equal(step_c[0], _numpy_obs(compiled))
        assert step_c[1:4] == step_n[1:4]
        assert np.array_equal(compiled._target, numpy_._target) and np.array_equal(compiled._velocity, numpy_._velocity)
        walls += bool(np.any(np.abs(compiled._target) >= compiled.region_m / 2 - 1e-12))
        if step_c[2] or step_c[3]:
            break
    assert walls > 0  # the walls were reached: the clipped glide was compared too
