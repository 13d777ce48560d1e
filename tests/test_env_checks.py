"""The checks every environment makes (envs/checks.py): Wiping-v0 and both task environments
refuse the same mistakes with the same exception and the same words."""

import numpy as np
import pytest
from gymnasium.error import ResetNeeded

from tmskills.envs import checks, wiping
from tmskills.envs.wiping import WipingEnv
from tmskills.errors import UserError
from tmskills.tasks import TankScheduleEnv, WipeDirtEnv, tank_schedule, wipe_dirt

ENVS = {  # each with a short episode, so the test reaches its end
    "Wiping-v0": lambda: WipingEnv("planar", 0.4, max_episode_s=0.05),
    "WipeDirt-v1": lambda: WipeDirtEnv(episode_s=0.2),
    "TankSchedule-v1": lambda: TankScheduleEnv(n_skills=2, wipe_range_s=(1.0, 1.1), hold_s=0.0),
}
SHARED = ("EpisodeGuard", "check_action", "real_arg", "int_arg", "reset_options")


def test_all_three_environments_use_the_one_module():
    """One home: the simulator and both tasks import the checks, none restates them."""
    for module in (wiping, wipe_dirt, tank_schedule):
        for name in SHARED:
            assert getattr(module, name) is getattr(checks, name), (module.__name__, name)
    for make in ENVS.values():
        assert isinstance(make()._guard, checks.EpisodeGuard)


@pytest.mark.parametrize("name", list(ENVS))
def test_the_same_mistakes_raise_the_same_errors(name):
    """Outside an episode a step is refused (ResetNeeded); a bad options object, an unknown
    option, a wrong action shape or a NaN action are refused with the same words everywhere."""
    env = ENVS[name]()
    shape = env.action_space.shape
    with pytest.raises(ResetNeeded, match=r"^call reset\(\) before step\(\)$"):
        env.step(np.zeros(shape))
    with pytest.raises(TypeError, match="^options must be a dict or None, got list$"):
        env.reset(options=[])
    with pytest.raises(ValueError, match=r"^unknown reset options \['nope'\]; use "):
        env.reset(options={"nope": 1})
    env.reset(seed=0)
    wrong = rf"^action must have shape \({shape[0]},\), got \({shape[0] + 1},\)$"
    with pytest.raises(ValueError, match=wrong):
        env.step(np.zeros(shape[0] + 1))
    with pytest.raises(ValueError, match="^action contains NaN or inf$"):
        env.step(np.full(shape, np.nan))
    while True:
        _, _, terminated, truncated, _ = env.step(np.zeros(shape))
        if terminated or truncated:
            break
    with pytest.raises(
        ResetNeeded,
        match=r"^the episode has ended \(terminated or truncated\); call "
        r"reset\(\) before stepping again$",
    ):
        env.step(np.zeros(shape))


@pytest.mark.parametrize("name", list(ENVS))
def test_an_action_beyond_the_space_acts_as_its_bound(name):
    """The action is clipped to the environment's own action space, whatever its units."""
    env = ENVS[name]()
    space = env.action_space
    beyond = np.where(np.arange(space.shape[0]) % 2 == 0, 10.0, -10.0) * np.maximum(np.abs(space.high), 1.0)
    bound = np.clip(beyond, space.low, space.high)
    env.reset(seed=0)
    obs_beyond = env.step(beyond)[0]
    env.reset(seed=0)
    assert np.array_equal(env.step(bound)[0], obs_beyond)


def test_the_guard_lets_the_simulator_advance_after_an_end_but_never_before_a_reset():
    """The task environments drive the simulator through advance(), which needs a reset only."""
    guard = checks.EpisodeGuard()
    with pytest.raises(ResetNeeded, match=r"^call reset\(\) before advance\(\)$"):
        guard.check_started("advance")
    guard.started()
    guard.ended()
    guard.check_started("advance")
    with pytest.raises(ResetNeeded, match="ended"):
        guard.check()


def test_argument_checks_name_the_argument():
    """A bool is not a number, a float not a whole number, and a pair must be ordered."""
    with pytest.raises(UserError, match="^friction must be a number, got bool True$"):
        checks.real_arg("friction", True, 0.0, 2.0)
    assert checks.real_arg("max_episode_s", np.inf, 0.0, None, allow_inf=True) == np.inf
    with pytest.raises(UserError, match="^width must be a whole number, got float 3.0$"):
        checks.int_arg("width", 3.0, 1, 8192)
    with pytest.raises(UserError, match="^force_range_n must satisfy 0 <= low < high <= 50 N"):
        checks.pair_arg("force_range_n", (8.0, 3.0), 0.0, 50.0, "N")


def _upside_down(skill):
    """The same skill with the tool turned half a turn about its x axis: z points away."""
    w, x, y, z = skill.quat.T
    skill.quat = np.stack([-x, w, z, -y], axis=1)  # q * (0, 1, 0, 0)


# What a hostile caller does to a skill before a reset, and the words of the refusal.
BAD_SKILLS = {
    "force_n = 1e6 after construction": (lambda s: setattr(s, "force_n", 1e6), "f_d"),
    "a NaN position after construction": (lambda s: s.position_m.__setitem__((3, 0), np.nan), "NaN"),
    "a zero quaternion after construction": (lambda s: s.quat.__setitem__(4, 0.0), "unit quaternion"),
    "the tool pointing away from the surface": (_upside_down, "away from the surface"),
}


@pytest.mark.parametrize("case", list(BAD_SKILLS))
@pytest.mark.parametrize("as_option", [True, False], ids=["new skill", "kept skill"])
def test_a_reset_revalidates_the_skill_and_changes_nothing_when_it_refuses(case, as_option):
    """A Skill is plain data: changed after it was accepted, it is refused by the next reset,
    which leaves the episode's skill as it was."""
    from tmskills.skills.planner import line_across_centre

    env = WipingEnv("planar", 0.4)
    good, bad = (line_across_centre("planar", 5.0, 0.05, 0.1) for _ in range(2))
    env.reset(options={"skill": bad if not as_option else good})
    edit, words = BAD_SKILLS[case]
    edit(bad)
    with pytest.raises(ValueError, match=words):
        env.reset(options={"skill": bad} if as_option else None)
    assert env.skill is (good if as_option else bad)


@pytest.mark.parametrize("name", list(ENVS))
@pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
def test_a_bad_seed_is_refused_before_the_reset_changes_anything(name, seed):
    env = ENVS[name]()
    env.reset(seed=0)
    before = env.unwrapped.np_random.bit_generator.state
    with pytest.raises(ValueError, match="seed must be None or a whole number >= 0"):
        env.reset(seed=seed)
    assert env.unwrapped.np_random.bit_generator.state == before


def test_the_seed_is_checked_before_a_new_skill_replaces_the_old_one():
    from tmskills.skills.planner import line_across_centre

    env = WipingEnv("planar", 0.4)
    a, b = line_across_centre("planar", 5.0, 0.05, 0.1), line_across_centre("planar", 6.0, 0.05, 0.12)
    env.reset(options={"skill": a})
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1, options={"skill": b})
    assert env.skill is a


@pytest.mark.parametrize(
    "make",
    [
        lambda t: WipingEnv("planar", tank_energy_j=t),
        lambda t: TankScheduleEnv(n_skills=1, tank_energy_j=t),
        lambda t: WipeDirtEnv(tank_energy_j=t),
    ],
    ids=["Wiping-v0", "TankSchedule-v1", "WipeDirt-v1"],
)
def test_a_tank_beyond_a_megajoule_is_refused_not_turned_into_an_infinite_reward(make):
    with pytest.raises(ValueError, match=r"tank_energy_j must be a finite number in \[0, 1e\+06\]"):
        make(1e308)


@pytest.mark.parametrize("mask_value", [np.nan, 0.5, 2.0])
def test_a_dirt_mask_of_anything_but_zero_and_one_is_refused(mask_value):
    env = WipeDirtEnv()
    mask = np.zeros((env.n_cells, env.n_cells))
    mask[3:6, 3:6] = 1.0
    mask[0, 0] = mask_value
    with pytest.raises(ValueError, match="mask of true/false"):
        env.reset(seed=0, options={"dirt": mask})
    env.reset(seed=0, options={"dirt": mask == 1.0})  # the same mask as bools is fine


@pytest.mark.parametrize(
    "make, steps", [(lambda: WipeDirtEnv(episode_s=30.0), 300), (lambda: WipingEnv("planar", max_episode_s=60.0), 6000)]
)
def test_an_episode_longer_than_the_registered_time_limit_is_said(make, steps):
    """gym.make's TimeLimit would truncate it silently at the registered step."""
    with pytest.warns(UserWarning, match=f"pass max_episode_steps={steps}"):
        make()
